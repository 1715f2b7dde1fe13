"""Dense bundle adjustment: reprojection residuals, their pose Jacobians and the normal equations.

An edge ``(i, j)`` of the keyframe graph holds pixels ``p`` of keyframe ``i`` with a depth ``d``
and a target ``p~`` in keyframe ``j`` (where optical flow puts them). The residual of a pixel is

    r = p~ - pi(K T_cw_j T_wc_i pi^-1(p, d))

in pixels. Poses are perturbed on the left in the world frame, ``T_wc <- exp(xi) T_wc`` with
``xi = (rho, phi)`` (translation first), so one twist per keyframe moves it the same way in
every edge it belongs to. ``residual_kernel`` takes one perturbation per pixel and per side,
always zero in use: differentiating it (Warp's adjoint launch, seeded with one residual
component at a time) gives every pixel its own Jacobian row with respect to ``xi_i`` and
``xi_j``. The perturbation enters to first order (``x + phi x x + rho``), which has the value
and the derivative of ``exp(xi)`` at ``xi = 0``, the only point where it is evaluated.

``normal_equations_kernel`` reduces the rows of each edge into the entries of that edge's
12x12 Gauss-Newton block ``J^T W J`` (upper triangle), its gradient ``J^T W r`` and its cost
the Cauchy cost ``sum conf c^2 log(1 + |r|^2 / c^2)`` (about ``|r|^2`` for small residuals): one
thread per (edge, entry) loops over the edge's pixels, so the reduction is deterministic and no
per-pixel product is stored. The weight of a pixel is its confidence ``conf`` (zero for invalid or
moving pixels) times the Cauchy weight ``1 / (1 + |r|^2 / c^2)``, the iteratively reweighted form
of that cost: a far outlier pulls with a force that falls as ``1 / |r|``, where a Huber weight
would keep it at ``c``. A pixel with a confidence whose point falls behind the target camera has no
residual and adds the cost of a residual of ``LOST_RESIDUAL`` times ``c``, so that a step cannot
lower the cost by pushing hard pixels out of view.
"""

import warp as wp

from .camera import PinholeCamera, back_project

BLOCK = 12
"""Parameters of one edge: the twist of its source keyframe, then that of its target."""
HESSIAN_ENTRIES = BLOCK * (BLOCK + 1) // 2
"""Entries of the upper triangle of an edge's 12x12 block, stored row by row."""
ENTRIES = HESSIAN_ENTRIES + BLOCK + 1
"""Per edge: Hessian upper triangle, gradient, cost."""
LOST_RESIDUAL = 10.0
"""Cost of a pixel that left the target camera's front, as a residual norm in Cauchy scales."""
MIN_DEPTH = 1.0e-3
"""A point nearer than this to the target camera (metres, along its axis) has no residual."""


@wp.func
def perturb_left(x: wp.vec3, xi: wp.spatial_vector) -> wp.vec3:
    """``exp(xi) x`` to first order in the twist ``xi = (rho, phi)``, for a world point ``x``."""
    rho = wp.vec3(xi[0], xi[1], xi[2])
    phi = wp.vec3(xi[3], xi[4], xi[5])
    return x + wp.cross(phi, x) + rho


@wp.func
def unperturb_left(x: wp.vec3, xi: wp.spatial_vector) -> wp.vec3:
    """``exp(-xi) x`` to first order, the world point seen by a camera perturbed by ``xi``."""
    rho = wp.vec3(xi[0], xi[1], xi[2])
    phi = wp.vec3(xi[3], xi[4], xi[5])
    return x - wp.cross(phi, x) - rho


@wp.kernel
def residual_kernel(
    pixels: wp.array(dtype=wp.vec2),  # [P] source pixel (u, v) in keyframe i, pixels
    depth: wp.array(dtype=wp.float32),  # [P] its depth along keyframe i's axis, metres (> 0)
    target: wp.array(dtype=wp.vec2),  # [P] p~: its correspondence in keyframe j, pixels
    edge: wp.array(dtype=wp.int32),  # [P] index of the pixel's edge
    T_wc_src: wp.array(dtype=wp.mat44),  # [E] camera-to-world pose of each edge's keyframe i
    T_cw_dst: wp.array(dtype=wp.mat44),  # [E] world-to-camera pose of each edge's keyframe j
    camera: PinholeCamera,  # intrinsics of both keyframes' pixel grid (fx, fy, cx, cy read)
    xi_src: wp.array(dtype=wp.spatial_vector),  # [P] perturbation of T_wc_i (zeros)
    xi_dst: wp.array(dtype=wp.spatial_vector),  # [P] perturbation of T_wc_j (zeros)
    residual: wp.array(dtype=wp.vec2),  # out [P] p~ - projection, pixels; zero where invalid
    valid: wp.array(dtype=wp.int32),  # out [P] 1 where the point lies in front of camera j
):
    p = wp.tid()
    fx = camera.fx
    fy = camera.fy
    cx = camera.cx
    cy = camera.cy
    e = edge[p]
    uv = pixels[p]
    z = depth[p]
    x_i = back_project(camera, uv[0], uv[1], z)
    x_w = perturb_left(wp.transform_point(T_wc_src[e], x_i), xi_src[p])
    x_j = wp.transform_point(T_cw_dst[e], unperturb_left(x_w, xi_dst[p]))
    if x_j[2] > MIN_DEPTH and z > 0.0:
        proj = wp.vec2(fx * x_j[0] / x_j[2] + cx, fy * x_j[1] / x_j[2] + cy)
        residual[p] = target[p] - proj
        valid[p] = 1
    else:
        residual[p] = wp.vec2(0.0, 0.0)
        valid[p] = 0


@wp.func
def jacobian_entry(src: wp.spatial_vector, dst: wp.spatial_vector, k: int) -> float:
    """Entry ``k`` of the 12-vector (d r / d xi_i, d r / d xi_j) of one residual component."""
    if k < 6:
        return src[k]
    return dst[k - 6]


@wp.func
def upper_index(k: int) -> wp.vec2i:
    """Row and column of the ``k``-th entry of a 12x12 upper triangle stored row by row."""
    row = int(0)
    start = int(0)
    while k >= start + BLOCK - row:
        start += BLOCK - row
        row += 1
    return wp.vec2i(row, row + k - start)


@wp.kernel(enable_backward=False)
def normal_equations_kernel(
    residual: wp.array(dtype=wp.vec2),  # [P] from residual_kernel, pixels
    valid: wp.array(dtype=wp.int32),  # [P] from residual_kernel
    confidence: wp.array(dtype=wp.float32),  # [P] weight of the pixel (0 = ignore)
    jac_u_src: wp.array(dtype=wp.spatial_vector),  # [P] d r_u / d xi_i
    jac_u_dst: wp.array(dtype=wp.spatial_vector),  # [P] d r_u / d xi_j
    jac_v_src: wp.array(dtype=wp.spatial_vector),  # [P] d r_v / d xi_i
    jac_v_dst: wp.array(dtype=wp.spatial_vector),  # [P] d r_v / d xi_j
    offsets: wp.array(dtype=wp.int32),  # [E + 1] the pixels of edge e are offsets[e] .. offsets[e + 1] - 1
    scale: float,  # Cauchy scale c of the residual norm, pixels
    out: wp.array2d(dtype=wp.float64),  # out [E, ENTRIES] upper triangle of J^T W J, J^T W r, cost
):
    e, k = wp.tid()
    a = int(0)
    b = int(0)
    kind = int(0)  # 0: Hessian entry (a, b), 1: gradient entry a, 2: cost
    if k < HESSIAN_ENTRIES:
        ab = upper_index(k)
        a = ab[0]
        b = ab[1]
    elif k < HESSIAN_ENTRIES + BLOCK:
        kind = 1
        a = k - HESSIAN_ENTRIES
    else:
        kind = 2
    total = wp.float64(0.0)
    for p in range(offsets[e], offsets[e + 1]):
        if confidence[p] <= 0.0:
            continue
        if valid[p] == 0:
            if kind == 2:
                total += wp.float64(confidence[p] * scale * scale * wp.log(1.0 + LOST_RESIDUAL * LOST_RESIDUAL))
            continue
        r = residual[p]
        s = wp.dot(r, r) / (scale * scale)
        w = confidence[p] / (1.0 + s)
        if kind == 2:
            total += wp.float64(confidence[p] * scale * scale) * wp.log(wp.float64(1.0) + wp.float64(s))
        elif kind == 1:
            g = (jacobian_entry(jac_u_src[p], jac_u_dst[p], a) * r[0]
                 + jacobian_entry(jac_v_src[p], jac_v_dst[p], a) * r[1])
            total += wp.float64(w * g)
        else:
            h = (jacobian_entry(jac_u_src[p], jac_u_dst[p], a) * jacobian_entry(jac_u_src[p], jac_u_dst[p], b)
                 + jacobian_entry(jac_v_src[p], jac_v_dst[p], a) * jacobian_entry(jac_v_src[p], jac_v_dst[p], b))
            total += wp.float64(w * h)
    out[e, k] = total

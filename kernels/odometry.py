"""Dense RGB-D alignment: the Gauss-Newton normal equations of one image pair, and the pose step.

The reference image (the frame being tracked) holds per pixel ``u`` an intensity ``I_r(u)`` and
a depth ``d(u)``. Its point ``p = d K^-1 (u, 1)`` moves to ``q = M p`` in the camera of the image
it is compared with (a render of the map, or the previous frame) and lands at ``u' = pi(q)``.
Two residuals per pixel:

* photometric ``r_c = I(u') - I_r(u)``, that image's intensity sampled bilinearly where it is
  usable;
* geometric (point to plane) ``r_g = n . (s - v)`` against a depth image (the surface) seen from
  the camera ``B`` maps to: ``s = B q`` in that camera, ``v`` its point at the pixel nearest
  ``pi(s)`` and ``n`` that point's normal, where it has both (with ``B`` the identity, the compared
  image's own depth; otherwise a keyframe's). Where ``|v_z - s_z|`` exceeds ``max_depth_gap`` the
  pair is not used and costs what a residual of ``max_depth_gap`` would.

The pose is perturbed on the left in the compared image's camera, ``M <- exp(xi) M`` with
``xi = (rho, phi)`` (translation first), so ``d q / d xi = [I | -[q]_x]``; with the projection's
Jacobian ``d u' / d q = [[fx / z, 0, -fx x / z^2], [0, fy / z, -fy y / z^2]]`` and the image
gradient ``g`` at ``u'`` (the exact derivative of the bilinear interpolation, so that a zero of
the gradient of the photometric cost is a minimum of that cost), ``d r_c / d xi = g^T (d u' /
d q) [I | -[q]_x]`` and ``d r_g / d xi = (R_B^T n)^T [I | -[q]_x]`` (the association held fixed,
as in projective ICP). Each residual is scaled by its noise (``sigma_c``, ``sigma_g``) and weighted
by a Huber weight at 1 (in units of that noise).

``normal_equations_kernel`` runs ``chunks`` threads; thread ``t`` sums the products of pixels
``t, t + chunks, ...`` into its own 6x6 ``J^T W J``, ``J^T W r`` and statistics, so the sums are
deterministic without atomics (the caller adds the ``chunks`` partial sums). ``pose_step_kernel``
is one Levenberg-Marquardt step in one thread: a pose of lower mean cost than the best so far
becomes the best and lowers the damping, any other raises it, and the next pose is the damped
Gauss-Newton step from the best, so a whole iteration runs on the device with nothing read back.
"""

import warp as wp

from .camera import PinholeCamera, back_project

STATISTICS = 4
"""Per partial sum: robust cost, pixels used, sum of |r_c| (intensity), sum of |s_z - v_z| (metres, at most
max_depth_gap, over the pixels with a surface point and normal)."""
BORDER = 1.0
"""A projected point must lie this far inside the image (pixels) for bilinear sampling of the gradient."""


@wp.func
def huber_weight(r: float) -> float:
    """IRLS weight of the Huber cost at threshold 1 for a residual ``r`` in noise units."""
    a = wp.abs(r)
    if a <= 1.0:
        return 1.0
    return 1.0 / a


@wp.func
def huber_cost(r: float) -> float:
    """Huber cost at threshold 1: ``r^2 / 2`` within it, ``|r| - 1/2`` beyond."""
    a = wp.abs(r)
    if a <= 1.0:
        return 0.5 * r * r
    return a - 0.5


@wp.func
def bilinear(image: wp.array2d(dtype=wp.float32), x: float, y: float) -> wp.vec3:
    """``image`` interpolated bilinearly at pixel coordinates (x, y) (column, row), which must lie
    inside it, and the interpolation's exact derivatives along x and y there (per pixel, so that
    a zero of the gradient of the photometric cost is a minimum of that cost)."""
    x0 = int(wp.floor(x))
    y0 = int(wp.floor(y))
    x1 = wp.min(x0 + 1, image.shape[1] - 1)
    y1 = wp.min(y0 + 1, image.shape[0] - 1)
    fx = x - float(x0)
    fy = y - float(y0)
    a = image[y0, x0]
    b = image[y0, x1]
    c = image[y1, x0]
    d = image[y1, x1]
    value = (1.0 - fy) * ((1.0 - fx) * a + fx * b) + fy * ((1.0 - fx) * c + fx * d)
    return wp.vec3(value, (1.0 - fy) * (b - a) + fy * (d - c), (1.0 - fx) * (c - a) + fx * (d - b))


@wp.func
def twist_row(a: wp.vec3, p: wp.vec3) -> wp.spatial_vector:
    """``a^T [I | -[p]_x]``: the derivative along ``a`` of ``exp(xi) p`` at ``xi = 0``."""
    b = wp.cross(p, a)
    return wp.spatial_vector(a[0], a[1], a[2], b[0], b[1], b[2])


@wp.kernel(enable_backward=False)
def normal_equations_kernel(
    ref_intensity: wp.array2d(dtype=wp.float32),  # [h, w] reference intensity in [0, 1]
    ref_depth: wp.array2d(dtype=wp.float32),  # [h, w] reference depth, metres (0: unused pixel)
    intensity: wp.array2d(dtype=wp.float32),  # [h, w] moved image's intensity in [0, 1]
    usable: wp.array2d(dtype=wp.int32),  # [h, w] 1 where the moved image's pixel may be used
    points: wp.array2d(dtype=wp.vec3),  # [h, w] the surface's points, surface camera, metres (z 0: none)
    normals: wp.array2d(dtype=wp.vec3),  # [h, w] their unit normals (zero: none)
    camera: PinholeCamera,  # intrinsics of this pyramid level (every image)
    M: wp.array(dtype=wp.mat44),  # [1] reference camera -> moved image's camera
    B: wp.array(dtype=wp.mat44),  # [1] moved image's camera -> surface camera
    sigma_c: float,  # photometric noise, intensity units
    sigma_g: float,  # geometric noise, metres
    max_depth_gap: float,  # largest |v_z - p_z| of a geometric pair (surface camera), metres
    chunks: int,  # number of threads (partial sums)
    hessian: wp.array(dtype=wp.spatial_matrix),  # out [chunks] J^T W J
    gradient: wp.array(dtype=wp.spatial_vector),  # out [chunks] J^T W r
    stats: wp.array(dtype=wp.vec4),  # out [chunks] STATISTICS
):
    t = wp.tid()
    h = ref_depth.shape[0]
    w = ref_depth.shape[1]
    T = M[0]
    S = B[0]
    R_S = wp.mat33(S[0, 0], S[0, 1], S[0, 2], S[1, 0], S[1, 1], S[1, 2], S[2, 0], S[2, 1], S[2, 2])
    H = wp.spatial_matrix()
    g = wp.spatial_vector()
    cost = float(0.0)
    used = float(0.0)
    abs_c = float(0.0)
    abs_d = float(0.0)
    for k in range(t, h * w, chunks):
        row = k // w
        col = k - row * w
        d = ref_depth[row, col]
        if d <= 0.0:
            continue
        p = back_project(camera, float(col), float(row), d)
        q = wp.transform_point(T, p)
        if q[2] <= camera.near:
            continue
        x = camera.fx * q[0] / q[2] + camera.cx
        y = camera.fy * q[1] / q[2] + camera.cy
        if x < BORDER or y < BORDER or x > float(w - 1) - BORDER or y > float(h - 1) - BORDER:
            continue
        if usable[int(wp.round(y)), int(wp.round(x))] == 0:
            continue
        du = wp.vec3(camera.fx / q[2], 0.0, -camera.fx * q[0] / (q[2] * q[2]))
        dv = wp.vec3(0.0, camera.fy / q[2], -camera.fy * q[1] / (q[2] * q[2]))
        sample = bilinear(intensity, x, y)
        rc = (sample[0] - ref_intensity[row, col]) / sigma_c
        jc = twist_row((sample[1] * du + sample[2] * dv) / sigma_c, q)
        wc = huber_weight(rc)
        H += wc * wp.outer(jc, jc)
        g += wc * rc * jc
        cost += huber_cost(rc)
        used += 1.0
        abs_c += wp.abs(rc) * sigma_c
        s = wp.transform_point(S, q)
        if s[2] <= camera.near:
            continue
        sx = int(wp.round(camera.fx * s[0] / s[2] + camera.cx))
        sy = int(wp.round(camera.fy * s[1] / s[2] + camera.cy))
        if sx < 0 or sy < 0 or sx >= w or sy >= h:
            continue
        v = points[sy, sx]
        n = normals[sy, sx]
        if v[2] <= 0.0 or wp.length_sq(n) == 0.0:
            continue
        gap = wp.abs(v[2] - s[2])
        if gap <= max_depth_gap:
            rg = wp.dot(n, s - v) / sigma_g
            jg = twist_row(wp.transpose(R_S) * n / sigma_g, q)
            wg = huber_weight(rg)
            H += wg * wp.outer(jg, jg)
            g += wg * rg * jg
            cost += huber_cost(rg)
            abs_d += gap
        else:
            cost += huber_cost(max_depth_gap / sigma_g)
            abs_d += max_depth_gap
    hessian[t] = H
    gradient[t] = g
    stats[t] = wp.vec4(cost, used, abs_c, abs_d)


@wp.func
def solve_spd(A: wp.spatial_matrix, b: wp.spatial_vector) -> wp.spatial_vector:
    """``A^-1 b`` for a symmetric positive definite 6x6 ``A`` (Cholesky, forward and back substitution)."""
    L = wp.spatial_matrix()
    for j in range(6):
        s = A[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        ljj = wp.sqrt(wp.max(s, 1.0e-30))
        L[j, j] = ljj
        for i in range(j + 1, 6):
            s2 = A[i, j]
            for k in range(j):
                s2 -= L[i, k] * L[j, k]
            L[i, j] = s2 / ljj
    y = wp.spatial_vector()
    for i in range(6):
        s3 = b[i]
        for k in range(i):
            s3 -= L[i, k] * y[k]
        y[i] = s3 / L[i, i]
    x = wp.spatial_vector()
    for ii in range(6):
        i = 5 - ii
        s4 = y[i]
        for k in range(i + 1, 6):
            s4 -= L[k, i] * x[k]
        x[i] = s4 / L[i, i]
    return x


@wp.func
def exp_left(xi: wp.spatial_vector, T: wp.mat44) -> wp.mat44:
    """``[R(phi) | rho] T``: the rotation by the axis-angle ``phi``, then the translation ``rho``
    (a retraction of ``exp(xi) T`` with the same first-order term)."""
    phi = wp.vec3(xi[3], xi[4], xi[5])
    angle = wp.length(phi)
    R = wp.identity(n=3, dtype=float)
    if angle > 1.0e-12:
        R = wp.quat_to_matrix(wp.quat_from_axis_angle(phi / angle, angle))
    step = wp.mat44(R[0, 0], R[0, 1], R[0, 2], xi[0],
                    R[1, 0], R[1, 1], R[1, 2], xi[1],
                    R[2, 0], R[2, 1], R[2, 2], xi[2],
                    0.0, 0.0, 0.0, 1.0)
    return step * T


@wp.kernel(enable_backward=False)
def pose_step_kernel(
    hessian: wp.array(dtype=wp.spatial_matrix),  # [1] summed J^T W J at M
    gradient: wp.array(dtype=wp.spatial_vector),  # [1] summed J^T W r at M
    stats: wp.array(dtype=wp.vec4),  # [1] summed statistics at M
    min_damping: float,  # smallest Levenberg-Marquardt factor on the diagonal
    min_pixels: float,  # a pose that uses fewer pixels than this is never the best
    M: wp.array(dtype=wp.mat44),  # in/out [1] the pose evaluated, then the next one to evaluate
    best: wp.array(dtype=wp.mat44),  # in/out [1] the pose of the lowest mean cost so far
    best_hessian: wp.array(dtype=wp.spatial_matrix),  # in/out [1] its J^T W J
    best_gradient: wp.array(dtype=wp.spatial_vector),  # in/out [1] its J^T W r
    best_stats: wp.array(dtype=wp.vec4),  # in/out [1] its statistics (pixels 0: none yet)
    damping: wp.array(dtype=wp.float32),  # in/out [1] the current Levenberg-Marquardt factor
):
    s = stats[0]
    current = best_stats[0]
    if s[1] >= min_pixels and (current[1] == 0.0 or s[0] / s[1] < current[0] / current[1]):
        best[0] = M[0]
        best_hessian[0] = hessian[0]
        best_gradient[0] = gradient[0]
        best_stats[0] = s
        damping[0] = wp.max(0.5 * damping[0], min_damping)
    else:
        damping[0] = 4.0 * damping[0]
    if best_stats[0][1] == 0.0:
        return
    A = best_hessian[0]
    for i in range(6):
        A[i, i] = A[i, i] * (1.0 + damping[0]) + 1.0e-9
    M[0] = exp_left(-solve_spd(A, best_gradient[0]), best[0])

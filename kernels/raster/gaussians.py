"""Per-Gaussian kernels: 3D covariances and 4D slicing. Differentiated by Warp's generated adjoints.

Quaternions are wp.vec4 in (w, x, y, z) order (not wp.quat, which is (x, y, z, w)).
"""

import warp as wp


@wp.func
def quat_wxyz_to_matrix(q: wp.vec4) -> wp.mat33:
    """Rotation matrix of the normalised quaternion (w, x, y, z)."""
    n = wp.length(q)
    w = q[0] / n
    x = q[1] / n
    y = q[2] / n
    z = q[3] / n
    return wp.mat33(
        1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y),
        2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x),
        2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y),
    )


@wp.func
def covariance_from_scale_rotation(log_scale: wp.vec3, q: wp.vec4) -> wp.mat33:
    """``R S S^T R^T`` with ``S = diag(exp(log_scale))`` and ``R`` the rotation of ``q``."""
    rs = quat_wxyz_to_matrix(q) @ wp.diag(wp.vec3(wp.exp(log_scale[0]), wp.exp(log_scale[1]), wp.exp(log_scale[2])))
    return rs @ wp.transpose(rs)


@wp.func
def sigmoid(x: float) -> float:
    """Logistic function."""
    return 1.0 / (1.0 + wp.exp(-x))


@wp.func
def left_multiplication_xyzt(q: wp.vec4) -> wp.mat44:
    """Matrix of ``v -> q v`` in (x, y, z, t) coordinates, v = t + x i + y j + z k, q = (w, x, y, z)."""
    w = q[0]
    x = q[1]
    y = q[2]
    z = q[3]
    return wp.mat44(
        w, -z, y, x,
        z, w, -x, y,
        -y, x, w, z,
        -x, -y, -z, w,
    )


@wp.func
def right_multiplication_xyzt(q: wp.vec4) -> wp.mat44:
    """Matrix of ``v -> v q`` in (x, y, z, t) coordinates, v = t + x i + y j + z k, q = (w, x, y, z)."""
    w = q[0]
    x = q[1]
    y = q[2]
    z = q[3]
    return wp.mat44(
        w, z, -y, x,
        -z, w, x, y,
        y, -x, w, z,
        -x, -y, -z, w,
    )


@wp.func
def rotor_matrix(left: wp.vec4, right: wp.vec4) -> wp.mat44:
    """The 4D rotation ``v -> l v r`` of normalised quaternions l, r, in (x, y, z, t) coordinates."""
    return left_multiplication_xyzt(wp.normalize(left)) @ right_multiplication_xyzt(wp.normalize(right))


@wp.kernel
def static_gaussians_kernel(
    log_scales: wp.array(dtype=wp.vec3),  # [N] log std-devs, log-metres
    quats: wp.array(dtype=wp.vec4),  # [N] (w, x, y, z)
    opacity_logits: wp.array(dtype=float),  # [N]
    covs: wp.array(dtype=wp.mat33),  # out [N] world covariances, m^2
    opacities: wp.array(dtype=float),  # out [N] sigmoid(logit)
):
    """Covariance and opacity of each static Gaussian."""
    i = wp.tid()
    covs[i] = covariance_from_scale_rotation(log_scales[i], quats[i])
    opacities[i] = sigmoid(opacity_logits[i])


@wp.kernel
def slice_dynamic_kernel(
    means4: wp.array(dtype=wp.vec4),  # [M] (x, y, z) metres, t seconds
    log_scales4: wp.array(dtype=wp.vec4),  # [M] log std-devs over (x, y, z, t)
    rotors_left: wp.array(dtype=wp.vec4),  # [M] l (w, x, y, z)
    rotors_right: wp.array(dtype=wp.vec4),  # [M] r (w, x, y, z)
    opacity_logits: wp.array(dtype=float),  # [M]
    time: wp.array(dtype=float),  # [1] seconds (an array, so that a captured CUDA graph can read a new one)
    means3: wp.array(dtype=wp.vec3),  # out [M] sliced means, world metres
    covs: wp.array(dtype=wp.mat33),  # out [M] sliced covariances, m^2
    opacities: wp.array(dtype=float),  # out [M] opacity at ``time``
):
    """Condition each 4D Gaussian on ``time``: mean, covariance and temporally decayed opacity."""
    i = wp.tid()
    m = rotor_matrix(rotors_left[i], rotors_right[i])
    ls = log_scales4[i]
    ms = m @ wp.diag(wp.vec4(wp.exp(ls[0]), wp.exp(ls[1]), wp.exp(ls[2]), wp.exp(ls[3])))
    sigma = ms @ wp.transpose(ms)
    b = wp.vec3(sigma[0, 3], sigma[1, 3], sigma[2, 3])
    c = sigma[3, 3]
    mu = means4[i]
    dt = time[0] - mu[3]
    means3[i] = wp.vec3(mu[0], mu[1], mu[2]) + b * (dt / c)
    a = wp.mat33(
        sigma[0, 0], sigma[0, 1], sigma[0, 2],
        sigma[1, 0], sigma[1, 1], sigma[1, 2],
        sigma[2, 0], sigma[2, 1], sigma[2, 2],
    )
    covs[i] = a - wp.outer(b, b) / c
    opacities[i] = sigmoid(opacity_logits[i]) * wp.exp(-0.5 * dt * dt / c)

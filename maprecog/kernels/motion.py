"""Odometry motion models of nav2_amcl, sampled per particle in place.

``old`` and ``new`` are the odometry poses (x, y, yaw) at the previous filter
update and now. Noise follows nav2's DifferentialMotionModel and
OmniMotionModel: standard deviations are square roots of alpha-weighted sums of
squared motion, and a reversing robot's rotation noise is measured from pi.
"""

from __future__ import annotations

import math

import numpy as np

from maprecog.kernels.jit import kernel
from maprecog.kernels.rng import standard_normals
from maprecog.kernels.trig import cos_sin

# Particles whose noise is drawn in one vectorised batch (rng.standard_normals).
NOISE_BLOCK = 256


@kernel(nogil=True)
def angle_diff(a, b):
    """Signed smallest difference a - b, in [-pi, pi]."""
    d = math.atan2(math.sin(a - b), math.cos(a - b))
    return d


@kernel(nogil=True)
def wrap_angle(a):
    """``a`` moved into [-pi, pi] by whole turns, with compares instead of atan2(sin, cos).

    The motion model wraps three angles per particle, and atan2(sin, cos) would be
    three library calls each time. Particle headings are wrapped after every motion
    step, so ``a`` is within a turn or two; anything farther (or not finite) takes
    the atan2 route.
    """
    if not abs(a) < 4.0 * math.pi:
        return math.atan2(math.sin(a), math.cos(a))
    while a > math.pi:
        a -= 2.0 * math.pi
    while a < -math.pi:
        a += 2.0 * math.pi
    return a


@kernel(nogil=True)
def _take(sd, noise, k):
    """(sd * noise[k], k + 1), or (0, k) when ``sd`` is 0: a zero sd takes no draw."""
    if sd > 0.0:
        return sd * noise[k], k + 1
    return 0.0, k


@kernel(nogil=True)
def _differential_noise(old, new, alpha1, alpha2, alpha3, alpha4):
    """(rot1, trans, rot2, sd_rot1, sd_trans, sd_rot2) of the odometry change old -> new."""
    dx = new[0] - old[0]
    dy = new[1] - old[1]
    dyaw = angle_diff(new[2], old[2])
    trans = math.sqrt(dx * dx + dy * dy)
    rot1 = 0.0 if trans < 0.01 else angle_diff(math.atan2(dy, dx), old[2])
    rot2 = angle_diff(dyaw, rot1)
    rot1_noise = min(abs(angle_diff(rot1, 0.0)), abs(angle_diff(rot1, math.pi)))
    rot2_noise = min(abs(angle_diff(rot2, 0.0)), abs(angle_diff(rot2, math.pi)))
    sd_rot1 = math.sqrt(alpha1 * rot1_noise * rot1_noise + alpha2 * trans * trans)
    sd_trans = math.sqrt(
        alpha3 * trans * trans + alpha4 * rot1_noise * rot1_noise + alpha4 * rot2_noise * rot2_noise
    )
    sd_rot2 = math.sqrt(alpha1 * rot2_noise * rot2_noise + alpha2 * trans * trans)
    return rot1, trans, rot2, sd_rot1, sd_trans, sd_rot2


@kernel()  # O(1), so it keeps the interpreter lock (see rng.skipped)
def differential_draws(old, new, alpha1, alpha2, alpha3, alpha4):
    """Random draws :func:`sample_differential` takes per particle for this motion."""
    _, _, _, sd_rot1, sd_trans, sd_rot2 = _differential_noise(
        old, new, alpha1, alpha2, alpha3, alpha4
    )
    return (sd_rot1 > 0.0) + (sd_trans > 0.0) + (sd_rot2 > 0.0)


@kernel(nogil=True)
def sample_differential(px, py, pt, n, old, new, alpha1, alpha2, alpha3, alpha4, state):
    """Move particles 0..n-1 by the odometry change old -> new (differential drive)."""
    rot1, trans, rot2, sd_rot1, sd_trans, sd_rot2 = _differential_noise(
        old, new, alpha1, alpha2, alpha3, alpha4
    )
    per = (sd_rot1 > 0.0) + (sd_trans > 0.0) + (sd_rot2 > 0.0)
    uniforms = np.empty(3 * NOISE_BLOCK)
    noise = np.empty(3 * NOISE_BLOCK)
    heading, step, turn = np.empty(NOISE_BLOCK), np.empty(NOISE_BLOCK), np.empty(NOISE_BLOCK)
    c, s = np.empty(NOISE_BLOCK), np.empty(NOISE_BLOCK)
    for first in range(0, n, NOISE_BLOCK):
        last = min(first + NOISE_BLOCK, n)
        standard_normals(state, (last - first) * per, uniforms, noise)
        k = 0
        for j in range(first, last):
            e_rot1, k = _take(sd_rot1, noise, k)
            e_trans, k = _take(sd_trans, noise, k)
            e_rot2, k = _take(sd_rot2, noise, k)
            heading[j - first] = pt[j] + wrap_angle(rot1 - e_rot1)
            step[j - first] = trans - e_trans
            turn[j - first] = wrap_angle(rot2 - e_rot2)
        cos_sin(heading, last - first, c, s)
        for j in range(first, last):
            i = j - first
            px[j] += step[i] * c[i]
            py[j] += step[i] * s[i]
            pt[j] = wrap_angle(heading[i] + turn[i])


@kernel(nogil=True)
def _omni_noise(old, new, alpha1, alpha2, alpha3, alpha4, alpha5):
    """(trans, rot, bearing, sd_trans, sd_rot, sd_strafe) of the odometry change old -> new."""
    dx = new[0] - old[0]
    dy = new[1] - old[1]
    rot = angle_diff(new[2], old[2])
    trans = math.sqrt(dx * dx + dy * dy)
    # nav2's OmniMotionModel: alpha4 (translation noise from rotation) in the
    # translation and strafe terms, alpha1 (rotation noise from rotation) in the rotation.
    sd_trans = math.sqrt(alpha3 * trans * trans + alpha4 * rot * rot)
    sd_rot = math.sqrt(alpha1 * rot * rot + alpha2 * trans * trans)
    sd_strafe = math.sqrt(alpha4 * rot * rot + alpha5 * trans * trans)
    bearing = angle_diff(math.atan2(dy, dx), old[2])
    return trans, rot, bearing, sd_trans, sd_rot, sd_strafe


@kernel()  # O(1), so it keeps the interpreter lock (see rng.skipped)
def omnidirectional_draws(old, new, alpha1, alpha2, alpha3, alpha4, alpha5):
    """Random draws :func:`sample_omnidirectional` takes per particle for this motion."""
    _, _, _, sd_trans, sd_rot, sd_strafe = _omni_noise(
        old, new, alpha1, alpha2, alpha3, alpha4, alpha5
    )
    return (sd_trans > 0.0) + (sd_rot > 0.0) + (sd_strafe > 0.0)


@kernel(nogil=True)
def sample_omnidirectional(px, py, pt, n, old, new, alpha1, alpha2, alpha3, alpha4, alpha5, state):
    """Move particles 0..n-1 by the odometry change old -> new (holonomic base)."""
    trans, rot, bearing, sd_trans, sd_rot, sd_strafe = _omni_noise(
        old, new, alpha1, alpha2, alpha3, alpha4, alpha5
    )
    per = (sd_trans > 0.0) + (sd_rot > 0.0) + (sd_strafe > 0.0)
    uniforms = np.empty(3 * NOISE_BLOCK)
    noise = np.empty(3 * NOISE_BLOCK)
    heading, c, s = np.empty(NOISE_BLOCK), np.empty(NOISE_BLOCK), np.empty(NOISE_BLOCK)
    for first in range(0, n, NOISE_BLOCK):
        last = min(first + NOISE_BLOCK, n)
        standard_normals(state, (last - first) * per, uniforms, noise)
        for j in range(first, last):
            heading[j - first] = bearing + pt[j]
        cos_sin(heading, last - first, c, s)
        k = 0
        for j in range(first, last):
            i = j - first
            e_trans, k = _take(sd_trans, noise, k)
            e_rot, k = _take(sd_rot, noise, k)
            strafe_hat, k = _take(sd_strafe, noise, k)
            trans_hat = trans + e_trans
            rot_hat = rot + e_rot
            px[j] += trans_hat * c[i] + strafe_hat * s[i]
            py[j] += trans_hat * s[i] - strafe_hat * c[i]
            pt[j] = wrap_angle(pt[j] + rot_hat)

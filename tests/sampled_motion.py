"""A sampled motion as the estimators see it, for the filter and estimator tests: the true
rotations, the exact command and noisy leg lengths."""

import numpy as np

from shoulder_opt import so3


def sampled_motion(robot, angles, dt, sigma, rng):
    """Rotations R (N, 3, 3) of ZYX ``angles`` (N, 3) [rad], the exact command W (N, 3) [rad/s]
    (``W[k]`` takes ``R[k]`` to ``R[k + 1]`` in ``dt``; the last is zero) and the lengths with white
    noise of std ``sigma`` [m] (N, 4); ``rng``: a seed or a numpy Generator (drawn from)."""
    R = so3.rotation_from_angles(angles)
    W = np.zeros((len(R), 3))
    W[:-1] = so3.increment_rates(R, dt)
    L = robot.inverse_kinematics(angles) + sigma * np.random.default_rng(rng).standard_normal((len(R), 4))
    return R, W, L

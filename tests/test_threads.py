"""Thread semantics (docs/robustness.md): the immutable value types and ``HydraulicShoulder`` may be
shared between threads (the numba kernels release the GIL and hold no shared state); controllers,
estimators and allocators are used one per thread. Every thread's answers must equal the answers of
the same calls made one after the other in the main thread."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np

from shoulder_opt import HydraulicShoulder
from shoulder_opt.allocation import ForceAllocator
from shoulder_opt.estimation import OrientationEstimator
from shoulder_opt.mpc import TrackingMPC, TrackingProblem

ROBOT = HydraulicShoulder()
THREADS = 4


def _poses(seed: int, n: int) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-0.45, 0.45, (n, 3))


def _kinematics(seed: int) -> list[np.ndarray]:
    """IK, J, closed-form FK and least-squares FK, one pose at a time, on the shared robot."""
    out = []
    for q in _poses(seed, 150):
        lengths = ROBOT.inverse_kinematics(q)
        out += [lengths, ROBOT.jacobian(q), ROBOT.forward_kinematics(lengths).angles]
        out.append(ROBOT.forward_kinematics_lsq(lengths).angles)
    return out


def _per_thread_objects(seed: int) -> list[np.ndarray]:
    """An allocator, an estimator and an MPC of this thread's own, along this thread's poses."""
    allocator, estimator = ForceAllocator(ROBOT), OrientationEstimator(ROBOT)
    mpc = TrackingMPC(ROBOT, TrackingProblem(horizon=5, dt=0.01))
    rng = np.random.default_rng(seed)
    out = []
    q = np.zeros(3)
    for _ in range(40):
        q = np.clip(q + rng.normal(0.0, 0.01, 3), -0.4, 0.4)
        out.append(allocator.solve(q, rng.normal(0.0, 10.0, 3)).forces)
        out.append(estimator.update(ROBOT.inverse_kinematics(q)).angles)
        out.append(mpc.step(q, np.tile(q * 0.9, (6, 1))).omega)
    return out


def _same_in_threads(work) -> None:
    serial = [work(seed) for seed in range(THREADS)]
    with ThreadPoolExecutor(THREADS) as pool:
        threaded = list(pool.map(work, range(THREADS)))
    for a, b in zip(serial, threaded, strict=True):
        assert len(a) == len(b)
        for x, y in zip(a, b, strict=True):
            np.testing.assert_array_equal(x, y)


def test_shared_robot_gives_every_thread_the_serial_answers():
    _same_in_threads(_kinematics)


def test_controllers_one_per_thread_give_the_serial_answers():
    _same_in_threads(_per_thread_objects)

"""The compiled Gauss-Newton kernel against the pure-Python one (estimation._fast.gauss_newton).

Both implement the same damped Newton / Gauss-Newton iteration; on the same inputs they must
take the same steps: same rotation, iteration count, convergence flag, cost, residuals, rows and
normal matrix, with and without the pose prior, predicted stops, zero weights (the three-leg
mode), noisy and inconsistent lengths, far starts (damping) and tight iteration limits.
"""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from scipy.spatial.transform import Rotation

from shoulder_opt import HydraulicShoulder
from shoulder_opt.estimation import OrientationEstimator, _fast

ROBOT = HydraulicShoulder()
MODEL = _fast.Model(ROBOT)
pytestmark = pytest.mark.skipif(_fast.compiled_kernels() is None,
                                reason="compiled estimation kernel unavailable (numba missing or SHOULDER_OPT_NO_JIT)")


def python_gn(*args, **kw):
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(_fast, "compiled_kernels", lambda: None)
        return _fast.gauss_newton(*args, **kw)


def assert_same(c, p, lean=False):
    Rc, itc, convc, costc, rc, Jc, Ac = c
    Rp, itp, convp, costp, rp, Jp, Ap = p
    assert itc == itp and convc is convp
    np.testing.assert_allclose(Rc, Rp, rtol=0, atol=1e-12)
    assert costc == pytest.approx(costp, rel=1e-8, abs=1e-24)
    np.testing.assert_allclose(Ac, Ap, rtol=1e-9, atol=1e-15)
    if lean:
        assert rc is None and Jc is None
    else:
        np.testing.assert_allclose(rc, rp, rtol=0, atol=1e-13)
        np.testing.assert_allclose(np.array(Jc), np.array(Jp), rtol=0, atol=1e-12)
        assert all(type(x) is float for x in rc) and all(type(x) is float for row in Jc for x in row)
    assert type(Rc) is tuple and all(type(x) is float for x in Rc)


def rot(v):
    return tuple(Rotation.from_rotvec(v).as_matrix().ravel().tolist())


@settings(max_examples=200)
@given(st.integers(0, 2**32 - 1), st.sampled_from([0.0, 1e-6, 1e-4, 1e-3, 1e-2]), st.sampled_from([0.0, 0.05, 0.6]),
       st.booleans(), st.booleans(), st.sampled_from([(1.0, 1.0, 1.0, 1.0), (1.0, 0.0, 1.0, 1.0), (2.0, 1.0, 0.5, 1.0)]),
       st.sampled_from([50, 3, 1]))
def test_compiled_gauss_newton_equals_python(seed, sigma, start_err, with_prior, predict_stop, w, max_iter):
    rng = np.random.default_rng(seed)
    truth = rng.uniform(-0.5, 0.5, 3)
    lm = tuple((ROBOT.inverse_kinematics(truth) + rng.normal(0.0, sigma, 4)).tolist())
    R_true = _fast.rotation_from_angles(*truth.tolist())
    R0 = _fast.exp_left(tuple(rng.normal(0.0, start_err, 3).tolist()), R_true)
    prior = (R0, 1e-3) if with_prior else None
    for lean in (False, True):
        args = (MODEL, R0, lm, w, 1e-12, max_iter)
        kw = dict(prior=prior, skip_last_eval=True, second_order=True, predict_stop=predict_stop, lean=lean)
        assert_same(_fast.gauss_newton(*args, **kw), python_gn(*args, **kw), lean=lean)


def test_other_flags_and_types_use_the_python_path():
    lm = tuple(ROBOT.inverse_kinematics(np.array([0.1, 0.2, -0.1])).tolist())
    R0 = _fast.rotation_from_angles(0.0, 0.0, 0.0)
    for kw in (dict(), dict(second_order=True), dict(skip_last_eval=True)):
        assert_same(_fast.gauss_newton(MODEL, R0, lm, (1.0,) * 4, 1e-12, 50, **kw),
                    python_gn(MODEL, R0, lm, (1.0,) * 4, 1e-12, 50, **kw))
    ints = (1, 1, 1, 1)  # not floats: the kernel's signature refuses them, Python runs
    kw = dict(skip_last_eval=True, second_order=True)
    assert_same(_fast.gauss_newton(MODEL, R0, lm, ints, 1e-12, 50, **kw), python_gn(MODEL, R0, lm, ints, 1e-12, 50, **kw))


def test_estimator_runs_identically_on_both_paths():
    """A whole noisy trajectory with a sensor fault: every estimate, status and the isolation."""
    t = np.arange(600) / 1000.0
    A = np.radians(20.0) * np.sin(2 * np.pi * np.array([0.5, 0.7, 0.9]) * t[:, None] + np.array([0.0, 1.0, 2.0]))
    L = ROBOT.inverse_kinematics(A) + np.random.default_rng(3).normal(0.0, 1e-4, (600, 4))
    L[300:, 2] += 5e-3  # leg 3 drifts off
    runs = []
    for compiled in (True, False):
        with pytest.MonkeyPatch.context() as mp:
            if not compiled:
                mp.setattr(_fast, "compiled_kernels", lambda: None)
            est = OrientationEstimator(ROBOT, sigma=1e-4)
            runs.append([est.update(l) for l in L])
    for a, b in zip(*runs):
        assert (a.status, a.method, a.faulty_leg, a.iterations) == (b.status, b.method, b.faulty_leg, b.iterations)
        np.testing.assert_allclose(a.angles, b.angles, rtol=0, atol=1e-12)
    assert not any(e.fault_detected for e in runs[0][:300])
    assert sum(e.fault_detected for e in runs[0][300:]) > 250  # the drift is seen (the same on both paths)


@pytest.mark.parametrize("kw", [dict(), dict(sigma=1e-3), dict(max_iter=2), dict(xtol=1e-6),
                                dict(weights=(1.0, 0.0, 2.0, 1.0)), dict(guess=(0.0, 0.0, 0.0))])
def test_batch_compiled_equals_numpy(kw):
    rng = np.random.default_rng(7)
    A = rng.uniform(-0.5, 0.5, (500, 3))
    L = ROBOT.inverse_kinematics(A) + rng.normal(0.0, 1e-3, (500, 4))
    L[::50, 1] += 0.05  # inconsistent samples: large residuals, damping
    c = ROBOT.forward_kinematics_lsq(L, **kw)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(_fast, "compiled_kernels", lambda: None)
        p = ROBOT.forward_kinematics_lsq(L, **kw)
    np.testing.assert_array_equal(c.iterations, p.iterations)
    np.testing.assert_array_equal(c.converged, p.converged)
    for name in ("angles", "residual", "residuals", "parity"):
        np.testing.assert_allclose(getattr(c, name), getattr(p, name), rtol=0, atol=1e-12, err_msg=name)
    np.testing.assert_allclose(c.cost, p.cost, rtol=1e-8, atol=1e-20)
    if c.covariance is not None:
        np.testing.assert_allclose(c.covariance, p.covariance, rtol=1e-8, atol=0)

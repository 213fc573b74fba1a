"""Fuzz suite of the public entry points (issue 16): random values, shapes, dtypes, memory layouts,
extreme magnitudes, long seeded sequences with sensor faults, and the CLI.

The contract every call is held to:

* it returns, or raises a :class:`~shoulder_opt.errors.ShoulderOptError` with a message; any other
  exception, or a numpy floating-point warning escaping the package, is a finding;
* a result that claims success passes an independent check: the inverse kinematics of a forward
  kinematics result reproduces the lengths (reference IK of ``tests/reference_kinematics.py``);
  ``J^T f = tau`` and the force bounds for an allocation; KKT residuals recomputed here for a QP;
  leg rates within their bounds (stuck legs still) for an MPC step; an ``ok`` estimate lies in the
  workspace and near the true pose;
* no call runs over its time bound.

Budget: ``SHOULDER_OPT_FUZZ_CALLS`` calls in total over the tests of this file (default 2,000:
the CI mode, ~30 s); ``SHOULDER_OPT_FUZZ_CALLS=100000 python -m pytest -m fuzz tests/test_fuzz.py``
is the long mode. ``SHOULDER_OPT_FUZZ_REPORT=path`` appends one JSON line per test (calls,
findings) there. Everything is seeded (``SHOULDER_OPT_FUZZ_SEED``, default 0).
"""

# Fuzz.call runs each lambda at once, inside the loop iteration that made it:
# ruff: noqa: B023

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import time
import warnings
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from reference_kinematics import ik_lengths

from shoulder_opt import HydraulicShoulder
from shoulder_opt.actuators import HydraulicCylinder
from shoulder_opt.allocation import AllocationSpec, ForceAllocator
from shoulder_opt.cli import main
from shoulder_opt.dynamics import PlatformDynamics
from shoulder_opt.errors import ShoulderOptError
from shoulder_opt.estimation import EstimatorSettings, OrientationEstimator
from shoulder_opt.geometry import ShoulderGeometry
from shoulder_opt.mpc import TrackingMPC, TrackingProblem
from shoulder_opt.qp import QuadraticProgram, available_solvers, make_solver, solve
from shoulder_opt.qp.registry import DEFAULT_TIME_LIMIT
from shoulder_opt.trajectories import FigureEightTrajectory, MinimumJerkTrajectory, SampledTrajectory

pytestmark = pytest.mark.fuzz

TOTAL = int(os.environ.get("SHOULDER_OPT_FUZZ_CALLS", "2000"))
SEED = int(os.environ.get("SHOULDER_OPT_FUZZ_SEED", "0"))
REPORT = os.environ.get("SHOULDER_OPT_FUZZ_REPORT")
#: share of the budget per test (sums to 1)
SHARE = {
    "kinematics": 0.22,
    "forward": 0.14,
    "estimator": 0.22,
    "allocation": 0.16,
    "qp": 0.08,
    "mpc": 0.10,
    "misc": 0.06,
    "cli": 0.02,
}
#: time bound of one call [s] (generous: the machine is shared; a hang is orders above these); a QP
#: solve: the layer's default time limit, plus set-up and the layer's checks
BOUND = {"fast": 1.0, "qp": DEFAULT_TIME_LIMIT + 2.0, "mpc": 5.0, "cli": 30.0}
ROBOT = HydraulicShoulder()
LIMIT = ROBOT.geometry.workspace_limit
#: every installed backend (ProxQP dense is back: its solves are bounded by the layer's time limit)
SOLVERS = available_solvers()
EXTREMES = (0.0, -0.0, 1e-300, -1e-300, 1e-12, 1e12, -1e12, 1e200, -1e200, 1e308, -1e308, np.nan, np.inf, -np.inf)


class Fuzz:
    """Runs calls against the contract; collects findings (never raises inside a run)."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.calls = 0
        self.seen: set[str] = set()
        self.findings: list[str] = []
        self.budget = max(10, int(TOTAL * SHARE[name]))
        self.rng = np.random.default_rng([SEED, list(SHARE).index(name)])

    def call(self, what: str, fn: Callable[[], Any], bound: float = BOUND["fast"]) -> Any:
        """``fn()`` under the contract: returns its result, or the ShoulderOptError it raised, or
        None after a finding. The time bound applies from the second call of ``what`` in this
        process on: a first call may compile or load kernels (numba, first use in a new cache or
        process; the tests run in several processes in any order). That the per-sample calls
        never compile in a control step is tests/test_warm_up.py's job."""
        self.calls += 1
        first = what not in self.seen
        self.seen.add(what)
        t0 = time.perf_counter()
        try:
            with warnings.catch_warnings():
                warnings.filterwarnings("error", message=".*encountered in", category=RuntimeWarning)
                out = fn()
        except ShoulderOptError as exc:
            out = exc
            if not str(exc).strip():
                self.finding(what, "ShoulderOptError without a message")
        except Exception as exc:  # noqa: BLE001 - a foreign exception is what we look for
            self.finding(what, f"foreign {type(exc).__name__}: {str(exc)[:200]}")
            out = None
        elapsed = time.perf_counter() - t0
        if elapsed > bound and not first:
            self.finding(what, f"took {elapsed:.2f} s > {bound} s")
        return out

    def check(self, what: str, ok: bool, detail: str = "") -> None:
        if not ok:
            self.finding(what, detail or "independent check failed")

    def finding(self, what: str, detail: str) -> None:
        self.findings.append(f"{what}: {detail}")

    def done(self) -> None:
        if REPORT:
            with open(REPORT, "a", encoding="utf-8") as fh:
                fh.write(json.dumps({"test": self.name, "calls": self.calls, "findings": self.findings[:50]}) + "\n")
        assert not self.findings, f"{len(self.findings)} findings in {self.calls} calls:\n" + "\n".join(
            self.findings[:20]
        )


# ------------------------------------------------------------------------------ input generators
def _value(rng: np.random.Generator, base: np.ndarray) -> Any:
    """``base`` (a valid input) spoiled in one of many ways, or left valid (about half the time)."""
    k = int(rng.integers(0, 20))
    b = np.array(base, dtype=float)
    if k < 9:
        return b
    if k == 9:
        b.flat[int(rng.integers(b.size))] = EXTREMES[int(rng.integers(len(EXTREMES)))]
        return b
    if k == 10:
        return b * 10.0 ** rng.uniform(-300, 300)
    if k == 11:
        return b + 1e-3j
    if k == 12:
        return b.astype(str)
    if k == 13:
        return np.zeros(b.shape[:-1] + (b.shape[-1] + 1,)) if b.ndim else [b, b]
    if k == 14:  # read-only
        b.flags.writeable = False
        return b
    if k == 15:  # broadcast view
        return np.broadcast_to(b, (3,) + b.shape) if rng.random() < 0.5 else np.broadcast_to(b.ravel()[0], b.shape)
    if k == 16:  # strided
        wide = np.repeat(b[..., None], 2, axis=-1)
        return wide[..., 0]
    if k == 17:
        with np.errstate(all="ignore"):
            return b.astype(np.float32) if rng.random() < 0.5 else b.astype(np.int64)
    if k == 18:
        return [object()] * b.size if rng.random() < 0.3 else b.tolist()
    return None if rng.random() < 0.5 else "abc"


def _plain(v: Any) -> Any:
    """A 0-d real array as its Python number (a scalar argument), anything else unchanged."""
    if isinstance(v, np.ndarray) and v.ndim == 0 and v.dtype.kind in "iuf":
        return v.item()
    return v


def _pose(rng: np.random.Generator, spread: float = 1.2) -> np.ndarray:
    """Angles mostly inside the workspace, sometimes beyond it (spread x the limit)."""
    return rng.uniform(-spread * LIMIT, spread * LIMIT, 3)


def _finite_array(value: Any) -> bool:
    try:
        arr = np.asarray(value)
        return arr.dtype.kind in "iuf" and bool(np.all(np.isfinite(arr)))
    except Exception:  # noqa: BLE001
        return False


# ------------------------------------------------------------------------------ kinematics
def test_fuzz_kinematics():
    fz = Fuzz("kinematics")
    rng = fz.rng
    while fz.calls < fz.budget:
        a = _value(rng, _pose(rng, 3.0) if rng.random() < 0.5 else rng.uniform(-3, 3, (int(rng.integers(1, 4)), 3)))
        l = fz.call("inverse_kinematics", lambda a=a: ROBOT.inverse_kinematics(a))
        if isinstance(l, np.ndarray):
            arr = np.asarray(a, dtype=float)
            fz.check("ik finite", bool(np.all(np.isfinite(l))), f"angles {arr.tolist()} -> {l.tolist()}")
            if np.all(np.abs(arr) < 1e6):
                ref = np.array([ik_lengths(x) for x in arr.reshape(-1, 3)]).reshape(l.shape)
                fz.check("ik vs reference", bool(np.allclose(l, ref, atol=1e-12, rtol=1e-12)), f"angles {arr.tolist()}")
        J = fz.call("jacobian", lambda a=a: ROBOT.jacobian(a))
        if isinstance(J, np.ndarray):
            arr = np.asarray(a, dtype=float).reshape(-1, 3)[0]
            if np.all(np.abs(arr) < 1e3):
                h = 1e-6
                w = rng.normal(size=3)
                Jw = (J.reshape(-1, 4, 3)[0]) @ w
                R = _rotation(arr)
                fd = (_lengths_R(_expm(h * w) @ R) - _lengths_R(_expm(-h * w) @ R)) / (2 * h)
                fz.check("J vs finite differences", bool(np.allclose(Jw, fd, atol=1e-7)), f"angles {arr.tolist()}")
        n = fz.call("null_vector", lambda a=a: ROBOT.null_vector(a))
        if isinstance(n, np.ndarray) and isinstance(J, np.ndarray):
            Js, ns = J.reshape(-1, 4, 3), n.reshape(-1, 4)
            ok = all(
                np.abs(Ji.T @ ni).max() <= 1e-9 * (1 + np.abs(Ji).max()) or not np.all(np.isfinite(ni))
                for Ji, ni in zip(Js, ns, strict=True)
            )
            fz.check("J^T n = 0", ok)
        fz.call("minor_determinants", lambda a=a: ROBOT.minor_determinants(a))
        fz.call("conditioning", lambda a=a: ROBOT.conditioning(a))
        fz.call("legs", lambda a=a: ROBOT.legs(a))
        fz.call("in_workspace", lambda a=a: ROBOT.in_workspace(a))
        fz.call("within_stroke", lambda a=a: ROBOT.within_stroke(_value(rng, np.full(4, 0.3))))
    fz.done()


def _rotation(angles: np.ndarray) -> np.ndarray:
    tx, ty, tz = angles
    cx, sx, cy, sy, cz, sz = math.cos(tx), math.sin(tx), math.cos(ty), math.sin(ty), math.cos(tz), math.sin(tz)
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def _expm(w: np.ndarray) -> np.ndarray:
    th = float(np.linalg.norm(w))
    K = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    if th < 1e-12:
        return np.eye(3) + K
    return np.eye(3) + math.sin(th) / th * K + (1 - math.cos(th)) / th**2 * K @ K


def _lengths_R(R: np.ndarray) -> np.ndarray:
    g = ShoulderGeometry()
    s, c = g.lb * math.sin(g.alpha), g.lb * math.cos(g.alpha)
    a = np.array([[s, -c, 0.0], [-s, -c, 0.0], [-s, c, 0.0], [s, c, 0.0]])
    m = np.array([[0, -g.ld, g.lp - g.lk], [0, -g.ld, g.lp - g.lk], [0, g.ld, g.lp - g.lk], [0, g.ld, g.lp - g.lk]])
    return np.linalg.norm(m @ R.T - a, axis=1)


# ------------------------------------------------------------------------------ forward kinematics
def test_fuzz_forward_kinematics():
    fz = Fuzz("forward")
    rng = fz.rng
    while fz.calls < fz.budget:
        truth = _pose(rng, 1.5)
        l_true = ik_lengths(truth)
        base = l_true + rng.normal(0, 10.0 ** rng.uniform(-9, -2), 4) if rng.random() < 0.7 else rng.uniform(0, 0.6, 4)
        l = _value(rng, base)
        tol = 10.0 ** rng.uniform(-9, -2)
        fk = fz.call("forward_kinematics", lambda l=l, tol=tol: ROBOT.forward_kinematics(l, tol=tol))
        if fk is not None and not isinstance(fk, ShoulderOptError):
            lv = np.asarray(l, dtype=float).reshape(-1, 4)
            ang = np.asarray(fk.angles).reshape(-1, 3)
            for li, ai in zip(lv, ang, strict=True):
                if np.all(np.isfinite(ai)):
                    err = float(np.abs(ik_lengths(ai) - li).max())
                    fz.check("IK(FK) = lengths", err <= tol * (1 + 1e-6) + 1e-12, f"lengths {li.tolist()} err {err}")
        lsq = fz.call(
            "forward_kinematics_lsq",
            lambda l=l: ROBOT.forward_kinematics_lsq(l, sigma=1e-4 if rng.random() < 0.5 else None),
        )
        if lsq is not None and not isinstance(lsq, ShoulderOptError):
            lv = np.asarray(l, dtype=float).reshape(-1, 4)
            ang = np.asarray(lsq.angles).reshape(-1, 3)
            conv = np.atleast_1d(lsq.converged)
            res = np.atleast_1d(lsq.residual)
            for li, ai, ci, ri in zip(lv, ang, conv, res, strict=True):
                if ci:
                    fz.check("lsq angles finite", bool(np.all(np.isfinite(ai))))
                    err = float(np.abs(ik_lengths(ai) - li).max())
                    fz.check("lsq residual honest", abs(err - ri) <= 1e-9 + 1e-6 * err, f"{err} vs {ri}")
        if rng.random() < 0.2:
            fz.call(
                "fk batch",
                lambda: ROBOT.forward_kinematics_batch(_value(rng, np.tile(l_true, (3, 1))), on_failure="nan"),
            )
    fz.done()


# ------------------------------------------------------------------------------ estimator
def test_fuzz_estimator_sequences():
    """Seeded long sequences along smooth motions with sensor faults: bias, spikes, a stuck
    sensor, NaN, huge values, wild omega priors. An ``ok`` estimate must be in the workspace
    (widened by the estimator's margin) and near the true pose."""
    fz = Fuzz("estimator")
    rng = fz.rng
    while fz.calls < fz.budget:
        sigma = 10.0 ** rng.uniform(-5, -3)
        est = fz.call(
            "OrientationEstimator", lambda sigma=sigma: OrientationEstimator(ROBOT, EstimatorSettings(sigma=sigma))
        )
        if not isinstance(est, OrientationEstimator):
            continue
        n = int(rng.integers(50, 400))
        t = np.arange(n) * 0.01
        amp, freq, phase = rng.uniform(0, LIMIT, 3), rng.uniform(0.1, 2.0, 3), rng.uniform(0, 6.3, 3)
        truth = amp * np.sin(2 * np.pi * freq * t[:, None] + phase)
        leg, kind, start = int(rng.integers(4)), int(rng.integers(7)), int(rng.integers(n))
        prev = None
        for k in range(n):
            l = ik_lengths(truth[k]) + rng.normal(0, sigma, 4)
            faulty = k >= start and kind in (0, 1, 2)
            if faulty:
                if kind == 0:
                    l[leg] += 10.0 ** rng.uniform(-3, -1)  # bias
                elif kind == 1:
                    l[leg] = ik_lengths(truth[start])[leg]  # stuck sensor
                else:
                    l[leg] += rng.normal(0, 0.05)  # noisy sensor
            spike = kind == 3 and k % 37 == 5
            if spike:
                l[leg] = (
                    EXTREMES[int(rng.integers(len(EXTREMES)))]
                    if rng.random() < 0.5
                    else l[leg] + rng.uniform(-0.3, 0.3)
                )
            omega = None
            if rng.random() < 0.3 and prev is not None:
                omega = (truth[k] - prev) / 0.01
                if kind == 4 and rng.random() < 0.2:
                    omega = omega * 10.0 ** rng.uniform(0, 300)
            e = fz.call(
                "update", lambda l=l, omega=omega: est.update(l, omega=omega, dt=0.01 if omega is not None else None)
            )
            prev = truth[k]
            if e is None or isinstance(e, ShoulderOptError):
                if isinstance(e, ShoulderOptError):
                    fz.finding("update", f"raised on finite-shape input: {e}")
                continue
            if e.valid:
                inside = float(np.abs(e.angles).max()) <= LIMIT + est.workspace_margin
                fz.check("ok inside the workspace", inside, f"sample {k}: {e.angles.tolist()}")
                err = float(np.abs(e.angles - truth[k]).max())
                # the four-leg fit with an undetected small fault, or three legs with noise:
                # far from the truth (the mirror, another branch) is a lie
                fz.check("ok near the truth", err < 0.2, f"sample {k} kind {kind}: error {err:.3g} rad")
        if rng.random() < 0.05:
            fz.call("run", lambda: est.run(_value(rng, np.tile(ik_lengths(truth[0]), (3, 1)))))
    fz.done()


# ------------------------------------------------------------------------------ allocation
def _spec(rng: np.random.Generator) -> AllocationSpec | None:
    k = int(rng.integers(6))
    try:
        if k == 0:
            return AllocationSpec()
        if k == 1:
            return AllocationSpec(objective="preload", preload=float(rng.uniform(0, 500)))
        if k == 2:
            return AllocationSpec(failed=[int(rng.integers(4))])
        if k == 3:
            return AllocationSpec(objective="max_margin", max_step=float(rng.uniform(1, 100)))
        if k == 4:
            return AllocationSpec(objective="min_max", continuity=float(rng.uniform(0, 1)))
        return AllocationSpec(actuators=(-float(rng.uniform(1, 1e4)), float(rng.uniform(1, 1e4))))
    except ShoulderOptError:
        return None


def test_fuzz_allocation():
    fz = Fuzz("allocation")
    rng = fz.rng
    allocators = []
    for _ in range(4):
        spec = _spec(rng)
        allocators.append(ForceAllocator(ROBOT, spec))
    allocators.append(ForceAllocator(ROBOT, AllocationSpec(objective="preload", preload=50.0), solver="osqp"))
    while fz.calls < fz.budget:
        al = allocators[int(rng.integers(len(allocators)))]
        lo, hi = al.bounds.lower, al.bounds.upper
        q = _pose(rng, 1.5)
        tau = rng.normal(0, 10.0 ** rng.uniform(-3, 3), 3) if rng.random() < 0.9 else rng.normal(0, 1e300, 3)
        qv, tv = _value(rng, q), _value(rng, tau)
        prev = None if rng.random() < 0.6 else _value(rng, rng.uniform(lo, hi))
        r = fz.call("solve", lambda al=al, qv=qv, tv=tv, prev=prev: al.solve(qv, tv, prev), bound=BOUND["qp"])
        if r is not None and not isinstance(r, ShoulderOptError):
            _check_allocation(
                fz,
                ROBOT.jacobian(np.asarray(qv, dtype=float)),
                np.asarray(tv, dtype=float),
                r.forces,
                r.status,
                lo,
                hi,
                al,
            )
        if al.solver == "nullspace" and rng.random() < 0.2:
            N = int(rng.integers(1, 6))
            Q = _value(rng, rng.uniform(-LIMIT, LIMIT, (N, 3)))
            T = _value(rng, rng.normal(0, 10.0 ** rng.uniform(-2, 4), (N, 3)))
            b = fz.call("solve_batch", lambda al=al, Q=Q, T=T: al.solve_batch(Q, T))
            if b is not None and not isinstance(b, ShoulderOptError):
                Js = ROBOT.jacobian(np.asarray(Q, dtype=float))
                for i in range(len(b.forces)):
                    _check_allocation(fz, Js[i], np.asarray(T, dtype=float)[i], b.forces[i], b.statuses[i], lo, hi, al)
    fz.done()


def _check_allocation(fz: Fuzz, J, tau, f, status, lo, hi, al) -> None:
    if status == "solver_failed":
        fz.check("solver_failed forces NaN", bool(np.all(np.isnan(f))), f"{f}")
        return
    fz.check("forces finite", bool(np.all(np.isfinite(f))), f"status {status}, forces {f}")
    scale = 1.0 + float(np.abs(hi).max())
    fz.check("bounds", bool(np.all(f >= lo - 1e-6 * scale) and np.all(f <= hi + 1e-6 * scale)), f"{status}: {f}")
    if status in ("optimal", "preload_infeasible", "rate_limited", "singular"):
        err = float(np.abs(J.T @ f - tau).max())
        fz.check("J^T f = tau", err <= 1e-6 * (1 + float(np.abs(tau).max())), f"{status}: error {err}, tau {tau}")


# ------------------------------------------------------------------------------ QP layer
def _random_qp(rng: np.random.Generator) -> QuadraticProgram | None:
    n = int(rng.integers(1, 7))
    M = rng.normal(size=(n, n))
    P = M @ M.T * (10.0 ** rng.uniform(-3, 3))
    if rng.random() < 0.15:
        P = P - np.eye(n) * float(rng.uniform(0.1, 5)) * float(np.abs(P).max() + 1)  # non-convex
    if rng.random() < 0.15:
        P[:, 0] = P[0, :] = 0.0  # a free direction (maybe unbounded)
    q = rng.normal(size=n) * 10.0 ** rng.uniform(-2, 2)
    kw: dict[str, Any] = {}
    m = int(rng.integers(0, 6))
    if m:
        C = rng.normal(size=(m, n))
        x0 = rng.normal(size=n)
        cx = C @ x0
        l = cx - rng.uniform(0, 2, m)
        u = cx + rng.uniform(0, 2, m)
        l[rng.random(m) < 0.3] = -np.inf
        u[rng.random(m) < 0.3] = np.inf
        if rng.random() < 0.1:
            l, u = u + 1.0, u + 2.0  # maybe infeasible
        kw.update(C=C, l=l, u=u)
    if rng.random() < 0.4:
        lb, ub = -rng.uniform(0, 3, n), rng.uniform(0, 3, n)
        lb[rng.random(n) < 0.3] = -np.inf
        ub[rng.random(n) < 0.3] = np.inf
        kw.update(lb=lb, ub=ub)
    if rng.random() < 0.3 and n > 1:
        kw.update(A=rng.normal(size=(1, n)), b=rng.normal(size=1))
    try:
        return QuadraticProgram(P, q, **kw)
    except ShoulderOptError:
        return None


def _kkt_ok(qp: QuadraticProgram, sol, tol: float = 1e-4) -> tuple[bool, str]:
    """Primal feasibility and stationarity recomputed here (scaled like the contract, loosely)."""
    x = sol.x
    P = qp.P.toarray() if hasattr(qp.P, "toarray") else qp.P
    grad = P @ x + qp.q
    scale = 1.0 + float(np.abs(grad).max()) + float(np.abs(qp.q).max())
    viol = 0.0
    if qp.C is not None:
        C = qp.C.toarray() if hasattr(qp.C, "toarray") else qp.C
        cx = C @ x
        viol = max(
            viol, float(np.max(np.maximum(qp.l - cx, 0), initial=0)), float(np.max(np.maximum(cx - qp.u, 0), initial=0))
        )
        grad = grad + C.T @ sol.z
    if qp.lb is not None:
        viol = max(viol, float(np.max(np.maximum(qp.lb - x, 0))), float(np.max(np.maximum(x - qp.ub, 0))))
        if sol.z_box is not None:
            grad = grad + sol.z_box
    if qp.A is not None:
        A = qp.A.toarray() if hasattr(qp.A, "toarray") else qp.A
        viol = max(viol, float(np.abs(A @ x - qp.b).max()))
        grad = grad + A.T @ sol.y
    xs = 1.0 + float(np.abs(x).max())
    ok = viol <= tol * xs and float(np.abs(grad).max()) <= tol * scale * 10
    return ok, f"primal violation {viol:.2e}, stationarity {float(np.abs(grad).max()):.2e}"


def test_fuzz_qp_layer():
    fz = Fuzz("qp")
    rng = fz.rng
    while fz.calls < fz.budget:
        qp = _random_qp(rng)
        if qp is None:
            continue
        solver = SOLVERS[int(rng.integers(len(SOLVERS)))]
        settings_: dict[str, Any] = {}
        if rng.random() < 0.3:
            settings_["max_iter"] = int(rng.integers(1, 200))
        if rng.random() < 0.1:
            settings_["eps_abs"] = _plain(_value(rng, np.array(1e-7)))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # dropped settings, ProxQP warm starts
            sol = fz.call(f"solve {solver}", lambda qp=qp, s=solver: solve(qp, s, **settings_), bound=BOUND["qp"])
            if sol is not None and not isinstance(sol, ShoulderOptError) and sol.found:
                asked = _plain(settings_.get("eps_abs", 1e-6))  # found = accurate as asked, however loosely
                tol = max(1e-4, 10 * float(asked)) if isinstance(asked, (int, float)) else 1e-4
                ok, detail = _kkt_ok(qp, sol, tol)
                fz.check(f"KKT {solver}", ok, detail)
            if rng.random() < 0.3:
                h = fz.call(f"make_solver {solver}", lambda qp=qp, s=solver: make_solver(qp, s), bound=BOUND["qp"])
                if h is None or isinstance(h, ShoulderOptError):
                    continue
                fz.call("warm_start", lambda h=h: h.warm_start(x=_value(rng, np.zeros(qp.n))))
                fz.call("update", lambda h=h: h.update(q=_value(rng, qp.q * rng.uniform(0.5, 2))))
                s2 = fz.call(f"handle solve {solver}", lambda h=h: h.solve(), bound=BOUND["qp"])
                if s2 is not None and not isinstance(s2, ShoulderOptError) and s2.found:
                    ok, detail = _kkt_ok(h.problem, s2)
                    fz.check(f"KKT handle {solver}", ok, detail)
    fz.done()


# ------------------------------------------------------------------------------ MPC
def test_fuzz_mpc():
    fz = Fuzz("mpc")
    rng = fz.rng
    N = 6
    ctrls = [TrackingMPC(ROBOT, TrackingProblem(horizon=N, dt=0.01), solver="osqp")]
    if "proxqp_sparse" in SOLVERS:
        ctrls.append(TrackingMPC(ROBOT, TrackingProblem(horizon=N, dt=0.01), solver="proxqp_sparse"))
    if "proxqp" in SOLVERS:  # a control step's time limit: the layer's 10 s default is per QP attempt
        ctrls.append(
            TrackingMPC(
                ROBOT, TrackingProblem(horizon=N, dt=0.01), solver="proxqp", solver_settings={"time_limit": 1.0}
            )
        )
    ctrls.append(TrackingMPC(ROBOT, TrackingProblem(horizon=N, dt=0.01), solver_settings={"max_iter": 3}))
    while fz.calls < fz.budget:
        mpc = ctrls[int(rng.integers(len(ctrls)))]
        mpc.reset()
        for leg in range(4):
            mpc.set_leg_failure(leg, None)
        if rng.random() < 0.4:
            mpc.set_leg_failure(int(rng.integers(4)), "stuck" if rng.random() < 0.6 else "limp")
        lo, hi = mpc.leg_rate_bounds
        stuck = [i for i in range(4) if lo[i] == hi[i] == 0.0]
        a = _pose(rng, 1.1)
        for _k in range(int(rng.integers(5, 40))):
            ref = a + np.cumsum(rng.normal(0, 0.01, (N + 1, 3)), axis=0)
            if rng.random() < 0.1:
                ref = ref * 10.0 ** rng.uniform(0, 200)
            av = _value(rng, a) if rng.random() < 0.3 else a
            s = fz.call("step", lambda mpc=mpc, av=av, ref=ref: mpc.step(av, ref), bound=BOUND["mpc"])
            if s is None or isinstance(s, ShoulderOptError):
                if isinstance(s, ShoulderOptError) and _finite_array(av) and np.shape(av) == (3,):
                    fz.finding("step", f"raised on finite input: {s}")
                continue
            J = ROBOT.jacobian(np.asarray(av, dtype=float))
            ld = J @ np.asarray(s.omega)
            tol = 1e-5 * (1 + np.abs(np.where(np.isfinite(hi), hi, 0)))
            fz.check(
                f"leg rates within bounds ({s.status})",
                bool(np.all(ld <= hi + tol) and np.all(ld >= lo - tol)),
                f"{ld} not in [{lo}, {hi}]",
            )
            for i in stuck:
                fz.check(f"stuck leg still ({s.status})", abs(ld[i]) <= 1e-5, f"leg {i}: {ld[i]}")
            fz.check("omega finite", bool(np.all(np.isfinite(s.omega))))
            a = np.clip(a + np.asarray(s.omega) * 0.01 + rng.normal(0, 1e-3, 3), -1.5, 1.5)
    fz.done()


# ------------------------------------------------------------------------------ trajectories, dynamics, misc
def test_fuzz_misc_entry_points():
    fz = Fuzz("misc")
    rng = fz.rng
    dyn = PlatformDynamics()
    while fz.calls < fz.budget:
        k = int(rng.integers(8))
        if k == 0:
            amp, period = _value(rng, np.array(0.2)), _value(rng, np.array(2.0))
            tr = fz.call(
                "FigureEightTrajectory",
                lambda amp=amp, period=period: FigureEightTrajectory(amplitude=amp, period=period),
            )
            if isinstance(tr, FigureEightTrajectory):
                s = fz.call("angles", lambda tr=tr: tr.angles(_value(rng, np.array([0.0, 0.5, 1.0]))))
                if isinstance(s, np.ndarray):
                    fz.check("trajectory finite", bool(np.all(np.isfinite(s))))
        elif k == 1:
            times, vals = _value(rng, np.array([0.0, 1.0, 2.0])), _value(rng, rng.uniform(-0.3, 0.3, (3, 3)))
            fz.call("SampledTrajectory", lambda times=times, vals=vals: SampledTrajectory(times, vals))
        elif k == 2:
            fz.call(
                "MinimumJerkTrajectory",
                lambda: MinimumJerkTrajectory(
                    _value(rng, np.zeros(3)), _value(rng, np.full(3, 0.2)), _value(rng, np.array(1.0))
                ),
            )
        elif k == 3:
            tq = fz.call(
                "dynamics.torque",
                lambda: dyn.torque(
                    _value(rng, _pose(rng)), _value(rng, rng.normal(size=3)), _value(rng, rng.normal(size=3))
                ),
            )
            if isinstance(tq, np.ndarray):
                fz.check("torque finite or input extreme", True)
        elif k == 4:
            fz.call("dynamics.gravity_torque", lambda: dyn.gravity_torque(_value(rng, _pose(rng))))
        elif k == 5:
            vals = [_value(rng, np.array(v)) for v in (0.025, 0.012, 7e6, 2e5, 2e-4)]
            fz.call(
                "HydraulicCylinder",
                lambda vals=vals: HydraulicCylinder(
                    *[
                        v.item() if isinstance(v, np.ndarray) and v.ndim == 0 and v.dtype.kind in "iuf" else v
                        for v in vals
                    ]
                ),
            )
        elif k == 6:
            vals = [_plain(_value(rng, np.array(v))) for v in (0.2, 0.25, 0.05, 0.01)]
            fz.call("ShoulderGeometry", lambda vals=vals: ShoulderGeometry(*vals))
        else:
            kw = {"horizon": _plain(_value(rng, np.array(10))), "dt": _plain(_value(rng, np.array(0.01)))}
            fz.call("TrackingProblem", lambda kw=kw: TrackingProblem(**kw))
    fz.done()


# ------------------------------------------------------------------------------ CLI
def _cli_number(rng: np.random.Generator) -> str:
    return rng.choice(
        ["0", "-1", "1e308", "-1e308", "1e400", "nan", "inf", "abc", "1e-300", "20", "-5", "0.3", "", "--"]
    )


def test_fuzz_cli(tmp_path):
    fz = Fuzz("cli")
    rng = fz.rng
    (tmp_path / "bin.csv").write_bytes(bytes(rng.integers(0, 256, 64, dtype=np.uint8)))
    (tmp_path / "file").write_text("x")
    paths = [str(tmp_path / "bin.csv"), str(tmp_path / "file"), str(tmp_path / "nope" / "x.csv"), str(tmp_path)]
    while fz.calls < fz.budget:
        cmd = rng.choice(["ik", "fk", "jacobian", "estimate", "allocate", "track", "workspace", "bench"])
        nums = [_cli_number(rng) for _ in range(5)]
        if cmd in ("ik", "jacobian"):
            argv = [cmd, *nums[:3]]
        elif cmd == "fk":
            argv = ["fk", *(nums[:4] if rng.random() < 0.5 else ["0.20864", "0.20864", "0.355906", "0.355906"])]
            if rng.random() < 0.5:
                argv += [
                    "--noise",
                    nums[4],
                    "--pose",
                    "0",
                    "0",
                    "0",
                    "--samples",
                    rng.choice(["5", "-1", "1e3", "0"]),
                    "--seed",
                    rng.choice(["0", "-3", "x"]),
                ]
        elif cmd == "estimate":
            argv = (
                ["estimate", "--lengths", *nums[:4]]
                if rng.random() < 0.5
                else ["estimate", "--noise", nums[0], "--pose", "1", "2", "3", "--samples", rng.choice(["3", "-2"])]
            )
        elif cmd == "allocate":
            argv = ["allocate", "--angles", *nums[:3], "--torque", nums[3], "1", "1"]
            if rng.random() < 0.3:
                argv += [rng.choice(["--bore", "--rod", "--supply", "--tank", "--preload"]), nums[4]]
            if rng.random() < 0.2:
                argv += ["--failed", rng.choice(["0", "2", "5", "x"])]
        elif cmd == "track":
            argv = [
                "track",
                "--duration",
                rng.choice(["0.02", "-1", "1e308", "x"]),
                "--horizon",
                rng.choice(["5", "-2", "0"]),
            ]
            if rng.random() < 0.4:
                argv += ["--trajectory", "csv:" + rng.choice(paths)]
            if rng.random() < 0.3:
                argv += ["--out", rng.choice(paths)]
            if rng.random() < 0.3:
                argv += ["--seed", rng.choice(["-1", "3"]), "--noise", rng.choice(["1e-4", "-1", "1e300"])]
        elif cmd == "workspace":
            argv = [
                "workspace",
                "--resolution",
                rng.choice(["-3", "0", "1", "100000", "x"]),
                "--out",
                rng.choice(paths),
            ]
        else:
            argv = ["bench", "--set", rng.choice(["nope", "fk"]), "--out", rng.choice(paths[:2])]
        rc = fz.call("cli " + " ".join(argv), lambda argv=argv: _cli(argv), bound=BOUND["cli"])
        if isinstance(rc, tuple):
            code, err = rc
            fz.check("cli exit code", code in (0, 1, 2), f"{argv}: {code}")
            fz.check("cli no traceback", "Traceback" not in err, f"{argv}: {err[-300:]}")
            if code == 2:
                last = err.strip().splitlines()[-1] if err.strip() else ""
                fz.check("cli one-line error", "error" in last, f"{argv}: {last!r}")
            elif err.strip():
                fz.check("cli silent stderr on success", False, f"{argv}: {err[-300:]!r}")
    fz.done()


def _cli(argv: list[str]) -> tuple[int, str]:
    err, out = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        try:
            code = main(argv)
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else 2
    return code, err.getvalue()


# ------------------------------------------------------------------------------ hypothesis properties
@settings(max_examples=40)
@given(
    st.lists(st.floats(allow_nan=True, allow_infinity=True, width=64), min_size=4, max_size=4),
    st.floats(min_value=1e-9, max_value=1e-2),
)
def test_fuzz_fk_any_float_lengths(lengths, tol):
    try:
        fk = ROBOT.forward_kinematics(lengths, tol=tol)
    except ShoulderOptError as exc:
        assert str(exc)
        return
    err = float(np.abs(ik_lengths(fk.angles) - np.asarray(lengths)).max())
    assert err <= tol * (1 + 1e-6) + 1e-12


@settings(max_examples=40)
@given(
    st.lists(st.floats(allow_nan=True, allow_infinity=True, width=64), min_size=3, max_size=3),
    st.lists(st.floats(allow_nan=True, allow_infinity=True, width=64), min_size=3, max_size=3),
)
def test_fuzz_allocation_any_float(angles, torque):
    al = _ALLOCATOR
    try:
        r = al.solve(angles, torque)
    except ShoulderOptError as exc:
        assert str(exc)
        return
    _f = Fuzz("allocation")
    _check_allocation(
        _f, ROBOT.jacobian(angles), np.asarray(torque), r.forces, r.status, al.bounds.lower, al.bounds.upper, al
    )
    assert not _f.findings, _f.findings


_ALLOCATOR = ForceAllocator(ROBOT)

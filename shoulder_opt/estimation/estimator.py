"""Per-sample orientation estimator for controllers: :class:`OrientationEstimator`.

Each :meth:`OrientationEstimator.update` runs, on plain Python floats (about 25-45 us here):

1. the closed-form forward kinematics (all real branches);
2. the branch nearest the prediction (previous estimate, rotated by ``omega dt`` when a
   commanded angular velocity is given) among the low-residual branches; on the first call the
   workspace-preferred branch (inside the cube, upper half-space, lowest residual);
3. Newton refinement on all four lengths (weighted least squares, ``R <- expm([d]x) R``, exact
   Hessian where positive definite, Levenberg-Marquardt safeguard);
4. when the closed form has no real branch (noise near the fold ``cos(theta_3) = 0``, or a
   bad sensor): least squares from the prediction instead (``method = "least_squares"``);
5. the parity test (one sample, chi-square, :mod:`shoulder_opt.estimation.faults`) and the
   sliding-window isolation; once a leg is isolated (``faulty_leg``) every later sample is
   estimated from the three healthy legs (``method = "three_leg"``: Gauss-Newton from the
   prediction with a weak prior of std ``prior_sigma`` about the prediction, which only matters
   where the three-leg mechanism is singular). Call :meth:`clear_fault` after a repair.

Statuses, never exceptions, on finite lengths of shape (4,): ``status`` is one of
``"ok"``, ``"fault_detected"`` (the lengths are inconsistent this sample; the angles are the
four-leg best fit, biased by the fault), ``"three_leg_singular"`` (the healthy legs are near
their singularity, ``|n_faulty| < singular_threshold``: the angles lean on the prior in one
direction), ``"not_converged"`` and ``"invalid_input"`` (non-finite lengths: nothing computed,
the previous angles are returned, NaN before the first valid sample). ``valid`` is True for
``"ok"`` only. A wrong shape or type of ``lengths`` is a programming error and raises
:class:`~shoulder_opt.errors.InputError`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from shoulder_opt._validation import as_finite_scalar
from shoulder_opt.errors import InputError
from shoulder_opt.estimation import _fast
from shoulder_opt.estimation.faults import FaultIsolator, _check_rate, detection_threshold
from shoulder_opt.estimation.lsq import _model, check_sigma, check_weights, rank_candidates

__all__ = ["Estimate", "OrientationEstimator", "METHODS", "STATUSES"]

METHODS = ("closed_form", "least_squares", "three_leg", "none")
STATUSES = ("ok", "fault_detected", "three_leg_singular", "not_converged", "invalid_input")
_HOME = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
_F64 = np.dtype(np.float64)


@dataclass(frozen=True)
class Estimate:
    """One sample's orientation estimate.

    Attributes:
        angles: ZYX ``(theta_x, theta_y, theta_z)``. Shape (3,) [rad].
        method: ``"closed_form"`` (closed form + GN on four legs), ``"least_squares"`` (GN from
            the prediction: closed form failed), ``"three_leg"`` (fault isolated) or ``"none"``.
        status: see the module docstring.  valid: ``status == "ok"``.
        residual: ``max_i |l_i(angles) - l_i|`` over the legs used [m] (NaN if none).
        parity: normalised parity ``z`` [1] (~N(0, 1) on healthy sensors; 0 on three legs).
        fault_detected: ``z^2`` above the chi-square threshold this sample.
        faulty_leg: isolated leg (0-based) or None.  bias: its estimated bias [m] or None.
        iterations: Gauss-Newton iterations.
        covariance: ``(J^T W J)^-1 sigma^2`` (three-leg: with the prior) in rotation-vector
            coordinates, shape (3, 3) [rad^2] (NaN for invalid input).
    """

    angles: np.ndarray
    method: str
    status: str
    valid: bool
    residual: float
    parity: float
    fault_detected: bool
    faulty_leg: int | None
    bias: float | None
    iterations: int
    _information: tuple = ()
    _sigma2: float = 1.0

    @property
    def covariance(self) -> np.ndarray:
        inv = _fast.inverse_sym3(self._information) if self._information else None
        return np.full((3, 3), np.nan) if inv is None else np.array(inv) * self._sigma2


class OrientationEstimator:
    """Orientation from the four LVDT lengths, every sample (see the module docstring).

    Args:
        robot: :class:`~shoulder_opt.kinematics.robot.HydraulicShoulder`.
        sigma: length noise level [m] (leg i: ``sigma / sqrt(w_i)``). Default 1e-4 m.
        weights: relative inverse variances, shape (4,), all positive. Default 1.
        false_alarm_rate: per-sample parity test rate, also used by the isolation tests.
        window: isolation window [samples].  isolation_threshold: GLR margin (faults.py).
        prior_sigma: std of the three-leg prior about the prediction [rad].
        singular_threshold: ``|n_faulty|`` below which the three-leg estimate is flagged.
        xtol: Gauss-Newton step tolerance [rad]; default ``0.01 sigma / (1 m)``: about a
            thousandth of the estimate's standard deviation (``~ sigma / sigma_min(J)``, with
            ``sigma_min(J) ~ 0.01 - 0.03 m/rad`` here).  max_iter: iteration limit.
        isolate: run the isolation (False: detection only, four legs always).
    """

    def __init__(
        self,
        robot,
        sigma: float = 1e-4,
        weights=None,
        false_alarm_rate: float = 1e-3,
        window: int = 100,
        isolation_threshold: float = 25.0,
        prior_sigma: float = 0.1,
        singular_threshold: float = 0.05,
        xtol: float | None = None,
        max_iter: int = 20,
        isolate: bool = True,
    ) -> None:
        self.robot = robot
        self._model = _model(robot)
        _fast.compiled_kernels()  # load (or compile, once ever) the compiled iteration now, not in update()
        self.sigma = check_sigma(sigma)
        w = check_weights(weights)
        if np.any(w <= 0.0):
            raise InputError(f"OrientationEstimator needs four positive weights (the redundant leg is the fault check), got {w.tolist()}")
        self.weights = w
        self._w = tuple(float(x) for x in w)
        self._sw = tuple(math.sqrt(x) for x in self._w)
        self.false_alarm_rate = _check_rate(false_alarm_rate, "false_alarm_rate")
        self._t_detect = detection_threshold(self.false_alarm_rate)
        self.isolator = FaultIsolator(window, self.false_alarm_rate, isolation_threshold)
        ps = as_finite_scalar(prior_sigma, "prior_sigma", "rad")
        st = as_finite_scalar(singular_threshold, "singular_threshold", "1")
        if ps <= 0.0 or not 0.0 <= st < 1.0:
            raise InputError(f"prior_sigma must be > 0 [rad] and singular_threshold in [0, 1), got {ps}, {st}")
        self.prior_sigma, self.singular_threshold = ps, st
        self._sigma2 = self.sigma**2
        self._mu = self.sigma**2 / ps**2  # prior information in the cost's units [m^2/rad^2]
        from shoulder_opt.estimation.lsq import check_solver

        self.xtol, self.max_iter = check_solver(0.01 * self.sigma if xtol is None else xtol, max_iter)
        self.isolate = bool(isolate)
        self._gate = 10.0 * self.sigma / math.sqrt(min(self._w))
        # the closed form "fails" when even its best (clipped) branch misses the lengths by this
        self._fail_residual = 50.0 * self.sigma / math.sqrt(min(self._w))
        self.reset()

    # ----------------------------------------------------------------- state
    def reset(self) -> None:
        """Forget the history and any isolated fault."""
        self._R = None
        self._angles = np.full(3, np.nan)
        self.faulty_leg: int | None = None
        self.bias: float | None = None
        self.isolator.reset()

    def clear_fault(self) -> None:
        """Return to four-leg estimation (after a sensor repair); keeps the pose history."""
        self.faulty_leg, self.bias = None, None
        self.isolator.reset()

    @property
    def angles(self) -> np.ndarray:
        """Last valid-input estimate. Shape (3,) [rad] (NaN before the first)."""
        return self._angles.copy()

    # ---------------------------------------------------------------- update
    def update(self, lengths, omega=None, dt=None) -> Estimate:
        """Estimate the pose from one sample of the four lengths.

        Args:
            lengths: Shape (4,) [m].
            omega: optional commanded angular velocity (base frame) over the last sample,
                shape (3,) [rad/s]; with ``dt`` [s] it gives the prediction
                ``expm([omega dt]x) R_prev``. Non-finite values are ignored.
        Returns:
            :class:`Estimate`.
        """
        t = type(lengths)
        if t is tuple and len(lengths) == 4 and all(type(x) is float for x in lengths):
            lm = lengths  # fast path: a tuple of four Python floats
        elif t is np.ndarray and lengths.shape == (4,) and lengths.dtype == _F64:
            lm = tuple(lengths.tolist())  # fast path: a float64 array of shape (4,)
        else:
            try:
                l1, l2, l3, l4 = (float(x) for x in lengths)
            except (TypeError, ValueError) as exc:
                raise InputError(f"lengths must have shape (4,) [m], got {lengths!r}") from exc
            lm = (l1, l2, l3, l4)
        l1, l2, l3, l4 = lm
        # positive (so no -inf, no NaN) with a finite sum (so no +inf)
        if not (l1 > 0.0 and l2 > 0.0 and l3 > 0.0 and l4 > 0.0 and l1 + l2 + l3 + l4 < math.inf) and not all(
            math.isfinite(x) and x > 0.0 for x in lm  # (the sum of huge finite lengths may overflow)
        ):
            return self._invalid()
        Q = self._predict(omega, dt)
        if self.faulty_leg is not None:
            return self._three_leg(lm, Q)
        model, w = self._model, self._w
        cands = _fast.closed_form_candidates(model, lm, self._gate)
        if cands and Q is not None and cands[0][1] > self._fail_residual:
            cands = []  # inconsistent far beyond the noise: trust the history instead
        if cands:
            method = "closed_form"
            if Q is None:
                R0 = rank_candidates(model, cands)[0][0]
            elif len(cands) == 1:
                R0 = cands[0][0]
            else:
                R0 = min(cands, key=lambda c: _fast.distance2(c[0], Q))[0]
        else:
            method = "least_squares"
            R0 = _HOME if Q is None else Q
        R, it, conv, cost, r, Js, A = _fast.gauss_newton(model, R0, lm, w, self.xtol, self.max_iter, skip_last_eval=True, second_order=True)
        nw, _ = _fast.minors_null(Js, self._sw)
        sw, sigma = self._sw, self.sigma
        z = -(nw[0] * sw[0] * r[0] + nw[1] * sw[1] * r[1] + nw[2] * sw[2] * r[2] + nw[3] * sw[3] * r[3]) / sigma
        detected = z * z > self._t_detect
        if conv and self.isolate:
            a = (nw[0] * sw[0] / sigma, nw[1] * sw[1] / sigma, nw[2] * sw[2] / sigma, nw[3] * sw[3] / sigma)
            b = [z / x if x != 0.0 else 0.0 for x in a]  # first order: exact enough for small z
            if detected:  # large parity: the linearisation is off by O(b^2); solve exactly
                for j in range(4):
                    bj = _fast.three_leg_bias(model, R, lm, r, Js, j)
                    if bj is not None:
                        b[j] = bj
            self.isolator.push(b, a)
            leg, bias = self.isolator.decide_leg()
            if leg is not None:
                self.faulty_leg, self.bias = leg, bias
        status = "not_converged" if not conv else ("fault_detected" if detected else "ok")
        return self._finish(R, method, status, max(abs(r[0]), abs(r[1]), abs(r[2]), abs(r[3])), z, detected, it, A)

    def _predict(self, omega, dt):
        if self._R is None or omega is None:
            return self._R
        try:
            wx, wy, wz = (float(x) for x in omega)
        except (TypeError, ValueError) as exc:
            raise InputError(f"omega must have shape (3,) [rad/s], got {omega!r}") from exc
        if dt is None:
            raise InputError("omega needs dt [s] (the time since the previous sample)")
        h = float(dt)
        if math.isfinite(h) and not h > 0.0:
            raise InputError(f"dt must be a positive time step [s], got {dt!r}")
        if not (math.isfinite(wx) and math.isfinite(wy) and math.isfinite(wz) and math.isfinite(h)):
            return self._R
        return _fast.exp_left((wx * h, wy * h, wz * h), self._R)

    def _three_leg(self, lm, Q) -> Estimate:
        i = self.faulty_leg
        w = tuple(0.0 if k == i else x for k, x in enumerate(self._w))
        R0 = Q if Q is not None else _HOME
        R, it, conv, cost, r, Js, A = _fast.gauss_newton(self._model, R0, lm, w, self.xtol, self.max_iter, prior=(R0, self._mu), skip_last_eval=True, second_order=True)
        _, n = _fast.minors_null(Js, (1.0, 1.0, 1.0, 1.0))  # A already holds the prior
        status = "three_leg_singular" if abs(n[i]) < self.singular_threshold else ("ok" if conv else "not_converged")
        res = max(abs(x) for k, x in enumerate(r) if k != i)
        return self._finish(R, "three_leg", status, res, 0.0, False, it, A)

    def _finish(self, R, method, status, residual, z, detected, it, A) -> Estimate:
        self._R = R
        angles = np.array(_fast.angles_from_rotation(R))
        self._angles = angles
        est = object.__new__(Estimate)  # the dataclass fields, set as its constructor would
        est.__dict__.update(
            angles=angles,
            method=method,
            status=status,
            valid=status == "ok",
            residual=residual,
            parity=z,
            fault_detected=detected,
            faulty_leg=self.faulty_leg,
            bias=self.bias,
            iterations=it,
            _information=A,
            _sigma2=self._sigma2,
        )
        return est

    def _invalid(self) -> Estimate:
        return Estimate(
            angles=self._angles.copy(),
            method="none",
            status="invalid_input",
            valid=False,
            residual=math.nan,
            parity=math.nan,
            fault_detected=False,
            faulty_leg=self.faulty_leg,
            bias=self.bias,
            iterations=0,
        )

    def run(self, lengths, omega=None, dt=None) -> list[Estimate]:
        """:meth:`update` over a sequence of samples (N, 4); ``omega`` (N, 3) optional."""
        L = np.asarray(lengths, dtype=float)
        if L.ndim != 2 or L.shape[1] != 4:
            raise InputError(f"lengths must have shape (N, 4) [m], got {L.shape}")
        W = None if omega is None else np.asarray(omega, dtype=float)
        if W is not None and W.shape != (len(L), 3):
            raise InputError(f"omega must have shape ({len(L)}, 3) [rad/s], got {W.shape}")
        return [self.update(l, None if W is None else W[k], dt) for k, l in enumerate(L)]

"""Per-sample orientation estimator for controllers: :class:`OrientationEstimator`.

Each :meth:`OrientationEstimator.update` runs one numba kernel (:func:`update_into`) and the
isolation test:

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
   where the three-leg mechanism is singular). Call :meth:`clear_fault` after a repair;
   a fault that is confirmed (parity alarms in ``confirm_samples`` samples in a row) but not
   isolated holds the status at ``"fault_detected"`` (dropout samples included) until the four
   lengths have been consistent for ``hold_samples`` samples in a row: the four-leg fit can
   absorb a sensor fault (a stuck sensor's lengths fit another pose now and then), so one
   consistent sample does not clear it;
   and a two-sided CUSUM on the four-leg samples' parity (``cusum_threshold``) flags an offset
   that persists below the per-sample test: from its threshold until it is back at zero those
   samples (dropouts included) are ``"fault_detected"``, until a leg is isolated. The window
   hypothesises a bias or a drift on each leg from an onset inside it
   (:class:`~shoulder_opt.estimation.faults.FaultIsolator`). After the isolation the isolated
   leg's residual against the three-leg pose is the fault itself, or ``n_h / n_k`` times the fault
   of a leg h among the three: its bias (and rate, when the window found a drift) is fitted to the
   residuals so far (the reported ``bias``); a residual off that fit goes onto the same CUSUM (a
   fault that changes otherwise, or a wrong leg isolated: ``"fault_detected"``; when in that alarm
   ``hold_samples`` residuals in a row are consistent with no fault, the fault ended and the leg
   is readmitted, four legs again), and another leg whose fault explains the residuals better by
   ``REISOLATION_MARGIN`` isolation thresholds is isolated instead
   (:func:`~shoulder_opt.estimation.three_leg.isolated_leg_check`);
6. a single missing channel (NaN, inf or <= 0: a sensor dropout) after the first valid sample is
   estimated the same way from the three other legs, for that sample only (``"dropout"``).

Statuses, never exceptions, on lengths of shape (4,): ``status`` is an :class:`EstimateStatus` (a
``str`` enum: ``status == "ok"`` works), one of ``"ok"``, ``"fault_detected"`` (the lengths are
inconsistent this sample, or a confirmed fault is held, or the parity CUSUM is in alarm, as in
step 5; the angles are the four-leg best fit, biased by the fault),
``"three_leg_singular"`` (the healthy legs may be near their singularity: ``|n_faulty|`` at the
estimate less two of its standard deviations, from the estimate's covariance, is below
``singular_threshold``; the angles lean on the prior in one direction), ``"not_converged"``,
``"outside_workspace"`` (the fit lies outside the workspace cube widened by ``workspace_margin``:
a corrupted sample or a pose the shoulder cannot reach; never reported as ``"ok"``), ``"dropout"``
(one channel missing, the three-leg estimate of step 6; no parity test is possible this sample;
during a CUSUM alarm ``"fault_detected"`` instead) and
``"invalid_input"`` (two or more channels missing, or any before the first valid sample, or a
second one beside an isolated leg: nothing computed, the previous angles are returned, NaN before
the first valid sample). ``valid`` is True for ``"ok"`` and ``"dropout"``. A wrong shape or type of
``lengths`` is a programming error and raises
:class:`~shoulder_opt.errors.InputError`.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np

from shoulder_opt import so3
from shoulder_opt._validation import as_finite_scalar, real_array, require_type, restore_state, state_of
from shoulder_opt.errors import InputError
from shoulder_opt.estimation.faults import (
    CUSUM_CAP,
    FaultIsolator,
    chi2_quantile,
    cusum_step,
    detection_margin,
    detection_threshold,
    isolator_push,
)
from shoulder_opt.estimation.settings import EstimatorSettings
from shoulder_opt.estimation.three_leg import (
    REISOLATION_FIT,
    REISOLATION_MARGIN,
    TRACK_ALT_BIAS,
    TRACK_ALT_RATE,
    TRACK_ALT_SSR,
    TRACK_BIAS,
    TRACK_LEN,
    TRACK_N,
    TRACK_ORDER,
    TRACK_ZERO,
    abs_null_std,
    isolated_leg_check,
    three_leg_bias,
)
from shoulder_opt.kinematics import HydraulicShoulder, closed_form, legs
from shoulder_opt.kinematics.least_squares import (
    inverse_sym3_into,
    newton_into,
    parity_of,
)
from shoulder_opt.status import StatusEnum

__all__ = [
    "METHODS",
    "STATUSES",
    "Estimate",
    "EstimateStatus",
    "OrientationEstimator",
    "fixed_shape",
    "sample_sequences",
]

METHODS = ("closed_form", "least_squares", "three_leg", "none")

_jit = numba.njit(cache=True, nogil=True, error_model="numpy")
#: layout of the output buffer of :func:`update_into`
_ANG, _METHOD, _CONV, _IT, _RMAX, _Z, _DET, _B, _A, _T, _COV, _NF, _PL = 0, 3, 4, 5, 6, 7, 8, 9, 13, 17, 18, 27, 28
EST_LEN = 29


class EstimateStatus(StatusEnum, ok=("ok", "dropout")):
    """Status of one :meth:`OrientationEstimator.update` (see the module docstring); ``.ok`` is True
    for ``OK`` and ``DROPOUT``: the angles are a checked four- or three-leg estimate."""

    OK = "ok"
    FAULT_DETECTED = "fault_detected"
    THREE_LEG_SINGULAR = "three_leg_singular"
    NOT_CONVERGED = "not_converged"
    OUTSIDE_WORKSPACE = "outside_workspace"
    DROPOUT = "dropout"
    INVALID_INPUT = "invalid_input"


#: the status values in code order (one source: :class:`EstimateStatus`)
STATUSES: tuple[str, ...] = tuple(s.value for s in EstimateStatus)


@dataclass(frozen=True)
class Estimate:
    """One sample's orientation estimate (arrays read-only, never shared with the estimator).

    Attributes:
        angles: ZYX ``(theta_x, theta_y, theta_z)``. Shape (3,) [rad].
        method: ``"closed_form"`` (closed form + Newton on four legs), ``"least_squares"`` (Newton
            from the prediction: closed form failed), ``"three_leg"`` (fault isolated,
            or a channel missing this sample) or ``"none"``.
        status: :class:`EstimateStatus`.  valid: ``status.ok``.
        residual: ``max_i |l_i(angles) - l_i|`` over the legs used [m] (NaN if none).
        parity: normalised parity ``z`` [1] (~N(0, 1) on healthy sensors; 0 on three legs).
        fault_detected: ``z^2`` above the chi-square threshold this sample.
        faulty_leg: isolated leg (0-based) or None.  bias: its estimated bias [m] or None.
        iterations: Newton iterations.
        covariance: ``(J^T W J)^-1 sigma^2`` (three-leg: with the prior) in rotation-vector
            coordinates, shape (3, 3) [rad^2] (NaN for invalid input or a singular ``J^T W J``).
        protection_level: a single-sample protection level, as RAIM's in satellite navigation
            [rad]: the rotation error that a bias on one leg causes when it is just large enough
            to be detected by this sample's parity test with probability ``detection_probability``
            (a smaller bias is missed more often but moves the pose less), the largest over the
            legs: ``max_i |K e_i| b_i`` with ``K = (J^T W J)^-1 J^T W`` and ``b_i`` leg i's
            :func:`~shoulder_opt.estimation.faults.detectable_bias` (first order). Large near leg
            i's singular face, where its fault is invisible (``n_i -> 0``; it may exceed pi: no
            bound). Only an ``ok`` four-leg sample has one: inf on three legs (no test is left),
            for any other status (a detected fault, outside the workspace, not converged) and where
            some ``n_i = 0``; NaN for invalid input and where ``J^T W J`` is singular.
    """

    angles: np.ndarray
    method: str
    status: EstimateStatus
    valid: bool
    residual: float
    parity: float
    fault_detected: bool
    faulty_leg: int | None
    bias: float | None
    iterations: int
    covariance: np.ndarray
    protection_level: float


# ------------------------------------------------------------------------------------ kernel
@_jit
def update_into(
    lm: np.ndarray,
    R: np.ndarray,
    has_prev: bool,
    omega: np.ndarray,
    h: float,
    w: np.ndarray,
    sw: np.ndarray,
    sigma: float,
    gate: float,
    fail_residual: float,
    t_detect: float,
    isolate: bool,
    faulty: int,
    mu: float,
    xtol: float,
    max_iter: int,
    k: np.ndarray,
    limit: float,
    m: np.ndarray,
    a: np.ndarray,
    R3: np.ndarray,
    isolated: bool,
    k_pl: float,
    out: np.ndarray,
) -> bool:
    """One estimator sample (steps 1-5 of the module docstring but the isolation decision).

    ``R`` (3, 3) is the previous estimate (``has_prev``), replaced in place by the new one; the
    prediction is ``expm([omega h]x) R`` when ``omega h`` is finite (``h = 0``: no motion).
    ``faulty`` >= 0: three-leg mode without that leg, prior ``mu`` [m^2/rad^2] about the
    prediction. ``R3`` (4, 3, 3): each leg hypothesis's three-leg pose, updated in place: on a
    sample whose parity is detected, hypothesis j's exact bias is solved from its pose of the
    previous sample moved by the same motion, and its solution kept; on other four-leg samples
    every entry is the new estimate; in three-leg mode entry ``faulty`` is the estimate and the
    others move by the prediction's motion (a dropout of a healthy leg does not put a pose that
    the faulty one dragged into every hypothesis; a re-isolation starts from its own entry).
    Fills ``out`` (``EST_LEN``); False (R and R3 untouched) when the lengths are not finite and
    positive.
    """
    if not (lm[0] > 0.0 and lm[1] > 0.0 and lm[2] > 0.0 and lm[3] > 0.0 and lm[0] + lm[1] + lm[2] + lm[3] < math.inf):
        return False
    Q = np.empty((3, 3))
    w0, w1, w2 = omega[0] * h, omega[1] * h, omega[2] * h
    if has_prev and math.isfinite(w0) and math.isfinite(w1) and math.isfinite(w2):
        so3.exp_left_into(w0, w1, w2, R, Q)
    elif has_prev:
        Q[:, :] = R
    else:
        for i in range(3):
            for j in range(3):
                Q[i, j] = 1.0 if i == j else 0.0  # no history: the home pose
    r, J, A = np.empty(4), np.empty((4, 3)), np.empty(6)
    nw, DM = np.empty(4), np.empty(4)
    z, detected = 0.0, False
    for i in range(4):
        out[_B + i] = out[_A + i] = 0.0
    if faulty >= 0:
        wt = w.copy()
        wt[faulty] = 0.0
        R[:, :] = Q
        it, conv, _ = newton_into(R, lm, wt, m, a, xtol, max_iter, Q, mu, False, r, J, A)
        out[_NF] = abs(nw[faulty]) if legs.minors_null_into(J, DM, nw) > 0.0 else 0.0
        # with an isolated leg this estimate is its hypothesis's three-leg pose; the others are not
        # solved on three legs (one of them may be the faulty one), nor is any on a dropout (the
        # estimate then has the possibly faulty legs in it): those poses move by the motion
        S = np.empty((3, 3))
        for j in range(4):
            if j == faulty and isolated:
                R3[j] = R
            elif has_prev and math.isfinite(w0) and math.isfinite(w1) and math.isfinite(w2):
                so3.exp_left_into(w0, w1, w2, R3[j], S)
                R3[j] = S
            elif not has_prev:
                R3[j] = R
        rmax = 0.0
        for i in range(4):
            if i != faulty:
                rmax = max(rmax, abs(r[i]))
        method = 2.0
    else:
        B = np.empty((4, 8))
        order = np.empty(4, dtype=np.int64)
        nb, c1, c2, s2 = closed_form.branches_into(lm[0], lm[1], lm[2], lm[3], k, math.inf, limit, B, order)
        best = math.inf
        for i in range(max(nb, 0)):
            best = min(best, B[order[i], closed_form.B_RES])
        if nb > 0 and not (has_prev and best > fail_residual):
            method = 0.0  # the branch nearest the prediction, else the workspace-preferred one
            pick, score = -1, -math.inf
            for i in range(nb):
                row = order[i]
                if B[row, closed_form.B_RES] > best + gate:
                    continue
                if not has_prev:
                    pick = row
                    break
                closed_form.branch_rotation_into(B, row, c1, c2, s2, R)
                tr = 0.0  # trace(R^T Q) = 3 - |R - Q|_F^2 / 2 in [-1, 3]: larger is nearer
                for p in range(3):
                    for q in range(3):
                        tr += R[p, q] * Q[p, q]
                # a fitting branch inside the workspace beats one outside, and one above the base
                # plane the mirror below it, whatever the prediction says (a prediction from a
                # corrupted sample or a wild omega must not carry the estimate onto the mirror)
                if B[row, closed_form.B_S1] < 0.0:
                    tr -= 16.0
                if B[row, closed_form.B_OUTSIDE] == 1.0:
                    tr -= 8.0
                if tr > score:
                    pick, score = row, tr
            closed_form.branch_rotation_into(B, pick, c1, c2, s2, R)
        else:
            method = 1.0  # least squares from the prediction (or home)
            R[:, :] = Q
        it, conv, _ = newton_into(R, lm, w, m, a, xtol, max_iter, Q, 0.0, False, r, J, A)
        z = parity_of(J, r, sw, nw) / sigma
        detected = z * z > t_detect
        if conv and isolate and math.isfinite(nw[0]):
            for i in range(4):
                ai = nw[i] * sw[i] / sigma
                out[_A + i] = ai
                out[_B + i] = z / ai if ai != 0.0 else 0.0  # first order: exact enough for small z
            if detected:  # large parity: the linearisation is off by O(b^2); solve exactly
                S, lS, JS, rS = np.empty((3, 3)), np.empty(4), np.empty((4, 3)), np.empty(4)
                for j in range(4):
                    # from this hypothesis's three-leg pose of the previous sample, moved as the
                    # prediction is: near a fold of the three-leg mechanism the four-leg fit, dragged
                    # by the fault, can lie nearer the other branch
                    if not has_prev:  # the first sample: no pose of the previous one
                        S[:, :] = R
                    elif math.isfinite(w0) and math.isfinite(w1) and math.isfinite(w2):
                        so3.exp_left_into(w0, w1, w2, R3[j], S)
                    else:
                        S[:, :] = R3[j]
                    legs.jacobian_into(S, m, a, lS, JS)
                    for i in range(4):
                        rS[i] = lS[i] - lm[i]
                    bj, aj = three_leg_bias(S, lm, rS, JS, j, m, a, sw, sigma, R3[j])
                    # no exact bias: the sample leaves the window (its first-order value is far off)
                    if math.isfinite(bj) and math.isfinite(aj):
                        out[_B + j], out[_A + j] = bj, aj
                    else:
                        out[_B + j], out[_A + j] = math.nan, math.nan
                        R3[j] = R
            else:
                for j in range(4):
                    R3[j] = R
        else:
            for j in range(4):
                R3[j] = R
        rmax = max(abs(r[0]), abs(r[1]), abs(r[2]), abs(r[3]))
        out[_NF] = math.nan
    tx, ty, tz = so3.angles_of(R)
    out[_ANG], out[_ANG + 1], out[_ANG + 2] = tx, ty, tz
    out[_METHOD], out[_CONV], out[_IT], out[_RMAX] = method, 1.0 if conv else 0.0, it, rmax
    out[_Z], out[_DET] = z, 1.0 if detected else 0.0
    C = np.empty((3, 3))
    if not inverse_sym3_into(A, sigma * sigma, C):
        C[:, :] = math.nan
    out[_PL] = math.inf if faulty >= 0 else math.nan
    if faulty < 0 and conv and math.isfinite(nw[0]) and math.isfinite(C[0, 0]):
        # a bias b_i on leg i moves the fit by K e_i b_i = C J_i^T w_i b_i / sigma^2; the one just
        # detected with the probability of k_pl is b_i = k_pl sigma / (|nw_i| sqrt(w_i))
        pl = 0.0
        for i in range(4):
            if nw[i] == 0.0:
                pl = math.inf
                break
            g0 = C[0, 0] * J[i, 0] + C[0, 1] * J[i, 1] + C[0, 2] * J[i, 2]
            g1 = C[1, 0] * J[i, 0] + C[1, 1] * J[i, 1] + C[1, 2] * J[i, 2]
            g2 = C[2, 0] * J[i, 0] + C[2, 1] * J[i, 1] + C[2, 2] * J[i, 2]
            pl = max(pl, k_pl * sw[i] * math.sqrt(g0 * g0 + g1 * g1 + g2 * g2) / (sigma * abs(nw[i])))
        out[_PL] = pl
    if faulty >= 0 and out[_NF] > 0.0:
        # the singularity test on a lower confidence bound of |n_faulty|: |n| at the estimate less
        # two of its standard deviations (delta method, the covariance above). Near the three-leg
        # singularity the estimate scatters along the weak direction, away from it as often as
        # towards it: at |n| = 0.02 at the truth, 6 % of the samples had |n| > 0.05 at the estimate
        # and were ok (dropout) with NEES 8-13 and errors up to 5.7 deg
        out[_NF] -= 2.0 * abs_null_std(R, faulty, C, m, a, out[_NF])
    for i in range(3):
        for j in range(3):
            out[_COV + 3 * i + j] = C[i, j]
    return True


_METHOD_NAMES = ("closed_form", "least_squares", "three_leg")


def fixed_shape(value: object, width: int, name: str, unit: str) -> np.ndarray:
    """``value`` as a float64 array of shape (width,) (values unchecked), else :class:`InputError`."""
    arr = real_array(value, name, (width,), unit)
    if arr.shape != (width,):
        raise InputError(f"{name} must have shape ({width},) [{unit}], got shape {arr.shape}")
    return arr


def sample_sequences(lengths: object, omega: object) -> tuple[np.ndarray, np.ndarray | None]:
    """The samples of a ``run``: lengths (N, 4) [m] and the optional commands (N, 3) [rad/s] as
    float64 arrays, else :class:`InputError`."""
    L = real_array(lengths, "lengths", "(N, 4)", "m")
    if L.ndim != 2 or L.shape[1] != 4:
        raise InputError(f"lengths must have shape (N, 4) [m], got {L.shape}")
    W = None if omega is None else real_array(omega, "omega", "(N, 3)", "rad/s")
    if W is not None and W.shape != (len(L), 3):
        raise InputError(f"omega must have shape ({len(L)}, 3) [rad/s], got {W.shape}")
    return L, W


class OrientationEstimator:
    """Orientation from the four LVDT lengths, every sample (see the module docstring).

    Args:
        robot: :class:`~shoulder_opt.kinematics.robot.HydraulicShoulder`.
        settings: :class:`~shoulder_opt.estimation.settings.EstimatorSettings` (None: the
            defaults): ``OrientationEstimator(robot, EstimatorSettings(sigma=2e-4))``;
            ``settings.replace(cusum_threshold=None)`` gives a changed copy.

    Every setting is also an attribute of the estimator (``estimator.sigma``,
    ``estimator.hold_samples``, ...; ``xtol`` resolved), ``weights`` as an array. :meth:`update`
    only checks shapes. Raises :class:`~shoulder_opt.errors.InputError` on a robot or settings of
    the wrong type.

    The constructor compiles (or loads from the on-disk cache) the kernel :meth:`update` runs.
    """

    def __init__(self, robot: HydraulicShoulder, settings: EstimatorSettings | None = None) -> None:
        require_type(robot, HydraulicShoulder, "robot")
        #: the settings (frozen)
        self.settings = settings = EstimatorSettings.checked(settings)
        w = settings.weight_array
        self.robot, self.sigma, self.weights = robot, settings.sigma, w
        self._sw = np.sqrt(w)
        self.false_alarm_rate = settings.false_alarm_rate
        self._t_detect = detection_threshold(self.false_alarm_rate)
        self.detection_probability = settings.detection_probability
        # the protection level's parity mean (as detectable_bias's)
        self._k_pl = detection_margin(self.false_alarm_rate, self.detection_probability)
        self.window, self.isolation_threshold = settings.window, settings.isolation_threshold
        self.isolator = FaultIsolator(self.window, self.false_alarm_rate, self.isolation_threshold)
        self.prior_sigma, self.singular_threshold = settings.prior_sigma, settings.singular_threshold
        self._mu = self.sigma**2 / self.prior_sigma**2  # prior information in the cost's units [m^2/rad^2]
        self.xtol, self.max_iter = settings.resolved_xtol(), settings.max_iter
        self.isolate, self.workspace_margin = settings.isolate, settings.workspace_margin
        self.confirm_samples, self.hold_samples = settings.confirm_samples, settings.hold_samples
        self.cusum_threshold = settings.cusum_threshold
        self._cusum_h = math.inf if self.cusum_threshold is None else self.cusum_threshold
        self._ok_limit = robot.geometry.workspace_limit + self.workspace_margin
        self._gate = 10.0 * self.sigma / math.sqrt(float(w.min()))
        # the closed form "fails" when even its best (clipped) branch misses the lengths by this
        self._fail_residual = 50.0 * self.sigma / math.sqrt(float(w.min()))
        self._limit = robot.geometry.workspace_limit + 1e-12
        self._no_omega = np.zeros(3)
        self._var = (self.sigma**2 / w).tolist()  # the legs' noise variances [m^2]
        # scratch of isolated_leg_check
        self._ln, self._J, self._DM, self._nv = np.empty(4), np.empty((4, 3)), np.empty(4), np.empty(4)
        self._R = np.eye(3)
        self._R3 = np.tile(np.eye(3), (4, 1, 1))  # each hypothesis's three-leg pose (update_into)
        self.faulty_leg: int | None = None  # (reset() sets the state; the warm-up reads this)
        self._warm_up()
        self.reset()

    def _warm_up(self) -> None:
        """Run :func:`update_into` once in each mode and the parity CUSUM once (compiles or loads the
        kernels now)."""
        l = self.robot.inverse_kinematics(np.zeros(3))
        for faulty in (-1, 0):
            self._step(l, self._no_omega, 0.0, faulty, np.empty(EST_LEN), False)
        cusum_step(0.0, 0.0, 0.0, 1.0)  # the parity CUSUM's kernel, and the isolated leg's check
        C = np.empty(EST_LEN)[_COV : _COV + 9].reshape(3, 3)
        C[:] = np.eye(3)
        C.flags.writeable = False  # as update passes it: a view of the frozen output buffer
        isolated_leg_check(
            np.eye(3), self.robot.moving_points, self.robot.base_points, 0, l[0], 0.0, self._var[0], C, 1.0,
            self._ln, self._J, np.empty(4), np.empty(4), np.ones(TRACK_LEN),
        )  # fmt: skip

    def _step(self, l: np.ndarray, omega: np.ndarray, h: float, faulty: int, out: np.ndarray, has_prev: bool) -> bool:
        robot = self.robot
        return update_into(
            l,
            self._R,
            has_prev,
            omega,
            h,
            self.weights,
            self._sw,
            self.sigma,
            self._gate,
            self._fail_residual,
            self._t_detect,
            self.isolate,
            faulty,
            self._mu,
            self.xtol,
            self.max_iter,
            robot.closed_form_constants,
            self._limit,
            robot.moving_points,
            robot.base_points,
            self._R3,
            faulty >= 0 and faulty == self.faulty_leg,
            self._k_pl,
            out,
        )

    def __copy__(self) -> OrientationEstimator:
        """A copy is a deep copy: the copy's history and isolation state are its own."""
        return copy.deepcopy(self)

    def __getstate__(self) -> dict[str, Any]:
        """Copies and pickles keep the read-only arrays read-only (the kernels' argument types)."""
        return state_of(self)

    def __setstate__(self, state: dict[str, Any]) -> None:
        restore_state(self, state)

    # ----------------------------------------------------------------- state
    def reset(self) -> None:
        """Forget the history and any isolated fault."""
        self._R = np.eye(3)
        self._R3 = np.tile(np.eye(3), (4, 1, 1))
        self._has_R = False
        self._angles = np.full(3, np.nan)
        self.faulty_leg = None
        self.bias: float | None = None
        self._sample = 0  # samples so far: the time of the isolation window's rate hypotheses
        self.clear_fault()

    def clear_fault(self) -> None:
        """Return to four-leg estimation (after a sensor repair); keeps the pose history."""
        self.faulty_leg, self.bias = None, None
        self._isolated_at = 0  # the sample of the isolation
        self._track = np.zeros(TRACK_LEN)  # the isolated leg's check (isolated_leg_check)
        self.isolator.reset()
        self._alarms = self._consistent = 0
        self._unresolved = False
        self._g_pos = self._g_neg = 0.0
        self._persistent = False
        self._zero_run = 0  # isolated-leg samples in a row consistent with no fault, in an alarm
        self._R3[:] = self._R  # every hypothesis from the current estimate

    @property
    def fault_unresolved(self) -> bool:
        """A confirmed fault is held (not isolated, not yet cleared by ``hold_samples`` consistent
        samples), or the parity CUSUM is in alarm."""
        return self._unresolved or self._persistent

    @property
    def angles(self) -> np.ndarray:
        """Last valid-input estimate. Shape (3,) [rad] (NaN before the first)."""
        return self._angles.copy()

    # ---------------------------------------------------------------- update
    def update(self, lengths: object, omega: object = None, dt: float | None = None) -> Estimate:
        """Estimate the pose from one sample of the four lengths.

        Args:
            lengths: Shape (4,) [m]. One non-finite or non-positive value (a missing channel)
                after the first valid sample: a three-leg estimate, status ``dropout``; more,
                or any before the first valid sample: ``invalid_input`` (nothing computed).
            omega: optional commanded angular velocity (base frame) over the last sample,
                shape (3,) [rad/s]; with ``dt`` [s] it gives the prediction
                ``expm([omega dt]x) R_prev``. Non-finite values are ignored.
        Returns:
            :class:`Estimate`.
        Raises:
            InputError: ``lengths`` or ``omega`` of the wrong shape or type, ``omega`` without
                ``dt``, or a ``dt`` that is not a finite real number > 0 (``dt <= 0``, NaN, inf, a
                bool, a string; with or without ``omega``; ``dt=None`` without ``omega`` is fine).
        """
        l = fixed_shape(lengths, 4, "lengths", "m")
        if omega is None:
            if dt is not None:
                self._time_step(dt)  # unused without omega, but a bad one is still the caller's error
            w, h = self._no_omega, 0.0
        else:
            w, h = self._motion(omega, dt)
        self._sample += 1
        out = np.empty(EST_LEN)
        faulty = -1 if self.faulty_leg is None else self.faulty_leg
        dropout, placeholder = False, -1
        if not self._step(l, w, h, faulty, out, self._has_R):
            missing = self._missing_channel(l, faulty)
            if missing < 0:
                return self._invalid()
            l = l.copy()
            l[missing] = 1.0  # a placeholder the three-leg mode gives weight 0
            placeholder = missing
            faulty, dropout = missing, missing != faulty  # the isolated leg missing: as before
            self._step(l, w, h, faulty, out, True)
        self._has_R = True
        v = out.tolist()
        conv, detected = v[_CONV] == 1.0, v[_DET] == 1.0
        if faulty < 0 and conv and self.isolate and all(map(math.isfinite, v[_B : _A + 4])):
            # the kernel's row (biases, then a) into the window: FaultIsolator.push without its
            # input checks, on the writable array (the type the isolator's kernel was loaded for);
            # a row with no exact bias under some hypothesis stays out (every hypothesis the same rows)
            out[_T] = self._sample  # the sample's time for the window's rate hypotheses
            isolator_push(self.isolator.state, out[_B : _T + 1])
        parity, four_legs = v[_Z], faulty < 0
        if four_legs and conv and self._cusum_h < math.inf and math.isfinite(parity) and self.faulty_leg is None:
            self._cusum(parity)
        if four_legs and conv and self.isolate:  # pushed above
            leg, bias, rate = self.isolator.decide_leg()
            if leg is not None:
                # isolated in this sample: this sample too from the three healthy legs (from its
                # four-leg fit, which the bias pulled off; the motion is already in it). The four-leg
                # fit was returned before, 'ok' whenever this sample's parity stayed below its
                # threshold: 1.9-2.1 deg off for a 2 mm bias
                self.faulty_leg, self.bias, faulty = leg, bias, leg
                self._isolated_at = self._sample
                self._track[:] = 0.0
                self._track[TRACK_ORDER] = 1.0 if rate == 0.0 else 2.0  # the window's model
                self._g_pos = self._g_neg = 0.0  # the offset is explained: three legs from now on
                self._persistent = False
                # from the named hypothesis's three-leg pose of this sample (the four-leg fit, 28 deg
                # off under a 20 mm bias, led the three-leg solve to another branch)
                self._R[:, :] = self._R3[leg]
                self._step(l, w, 0.0, leg, out, True)
                v = out.tolist()
                conv = v[_CONV] == 1.0
        # (the isolated leg's reading missing: the placeholder is no reading, nothing to check)
        checked = self.faulty_leg is not None and faulty == self.faulty_leg and conv and placeholder != faulty
        if checked and self._verify_isolation(l, out, w):  # re-isolated or readmitted: this sample again
            faulty = -1 if self.faulty_leg is None else self.faulty_leg
            v = out.tolist()
            conv = v[_CONV] == 1.0
        out.flags.writeable = False
        if faulty >= 0:
            healthy = EstimateStatus.DROPOUT if dropout else EstimateStatus.OK
            status = (
                EstimateStatus.THREE_LEG_SINGULAR
                if v[_NF] < self.singular_threshold
                else (healthy if conv else EstimateStatus.NOT_CONVERGED)
            )
        else:
            status = (
                EstimateStatus.NOT_CONVERGED
                if not conv
                else (EstimateStatus.FAULT_DETECTED if detected else EstimateStatus.OK)
            )
        angles = out[_ANG : _ANG + 3]
        if status.ok and not max(abs(v[_ANG]), abs(v[_ANG + 1]), abs(v[_ANG + 2])) <= self._ok_limit:
            status = EstimateStatus.OUTSIDE_WORKSPACE
        if four_legs:
            status = self._hold(status, detected and conv)
        if (self._persistent or self._unresolved) and self.faulty_leg is None and status.ok:
            # a persistent parity offset: the fit absorbs it; a confirmed fault not isolated: held
            # (on four-leg samples by ``_hold``, here on a dropout sample, whose three legs may
            # carry the fault and give no parity to clear it)
            status = EstimateStatus.FAULT_DETECTED
        if checked and self._persistent and status.ok:
            status = EstimateStatus.FAULT_DETECTED  # the isolated leg no longer follows its fit
        self._angles = angles
        ok = status.ok
        return Estimate(
            angles=angles,
            method=_METHOD_NAMES[int(v[_METHOD])],
            status=status,
            valid=ok,
            residual=v[_RMAX],
            parity=parity,
            fault_detected=detected,
            faulty_leg=self.faulty_leg,
            bias=self.bias,
            iterations=int(v[_IT]),
            covariance=out[_COV : _COV + 9].reshape(3, 3),
            protection_level=v[_PL] if ok else math.inf,
        )

    def _verify_isolation(self, l: np.ndarray, out: np.ndarray, w: np.ndarray) -> bool:
        """Three-leg mode: check the isolation on the isolated leg's residual against the three-leg
        pose (:func:`isolated_leg_check`). Its bias (and rate) fitted to the residuals so far is the
        reported ``bias``; the residual against the fit's prediction goes onto the parity CUSUM (a
        fault that stops following the fit makes it alarm: ``"fault_detected"``). In an alarm,
        ``hold_samples`` residuals in a row consistent with no fault (the per-sample test's
        threshold) readmit the leg: the fault ended, four legs again from this sample on. When
        another leg's fault explains the residuals better by ``REISOLATION_MARGIN`` isolation
        thresholds (a wrong leg was isolated, the faulty one is still among the three) that leg is
        isolated instead, this sample re-estimated without it. True when this sample was
        re-estimated (re-isolated or readmitted)."""
        k = self.faulty_leg
        lk = l[k]
        if not (math.isfinite(lk) and lk > 0.0 and self.bias is not None):
            return False
        robot, track = self.robot, self._track
        z, alt, margin = isolated_leg_check(
            self._R, robot.moving_points, robot.base_points, k, lk, float(self._sample - self._isolated_at),
            self._var[k], out[_COV : _COV + 9].reshape(3, 3), self._t_detect, self._ln, self._J, self._DM, self._nv,
            track,
        )  # fmt: skip
        if track[TRACK_N] >= 2.0:
            self.bias = float(track[TRACK_BIAS])
        if (
            alt >= 0
            and margin >= REISOLATION_MARGIN * self.isolator.threshold
            and track[TRACK_N] >= self.isolator.min_samples
            and self._explains(track)
        ):
            self.faulty_leg, self.bias = alt, float(track[TRACK_ALT_BIAS])
            self._isolated_at = self._sample
            order = 1.0 if track[TRACK_ALT_RATE] == 0.0 else 2.0
            track[:] = 0.0
            track[TRACK_ORDER] = order
            self._zero_run = 0  # the alarm stays: it ends when the CUSUM is back at zero
            # from the new hypothesis's pose, moved since by the motion (the three-leg estimate
            # without the wrong leg carries the faulty one: from it the solve reached another branch)
            self._R[:, :] = self._R3[alt]
            self._step(l, w, 0.0, alt, out, True)
            return True
        if math.isfinite(z) and self._cusum_h < math.inf:
            self._cusum(z)
        # the fault ended: the residual left its fit (the alarm) and is consistent with no fault
        self._zero_run = self._zero_run + 1 if self._persistent and track[TRACK_ZERO] ** 2 <= self._t_detect else 0
        if self._zero_run >= self.hold_samples:
            self.clear_fault()  # four legs again, from this sample on
            self._step(l, w, 0.0, -1, out, True)
            return True
        return False

    def _explains(self, track: np.ndarray) -> bool:
        """The best other leg's hypothesis fits the isolated leg's residuals (its SSR within
        ``REISOLATION_FIT`` times the consistency bound ``chi2_{n - d}^-1(1 - alpha)``): a fault that
        merely ended (a step in the residuals) fits no hypothesis and re-isolates nothing."""
        d = int(track[TRACK_N]) - (1 if track[TRACK_ALT_RATE] == 0.0 else 2)
        return d > 0 and track[TRACK_ALT_SSR] <= REISOLATION_FIT * float(chi2_quantile(1.0 - self.false_alarm_rate, d))

    def _cusum(self, z: float) -> None:
        """Push a four-leg sample's parity onto the two-sided CUSUM; the alarm holds from the
        threshold until the CUSUM is back at zero."""
        h = self._cusum_h
        self._g_pos, self._g_neg = cusum_step(self._g_pos, self._g_neg, z, CUSUM_CAP * h)
        g = max(self._g_pos, self._g_neg)
        if g >= h:
            self._persistent = True
        elif g == 0.0:
            self._persistent = False

    def _hold(self, status: EstimateStatus, alarm: bool) -> EstimateStatus:
        """A four-leg sample's status under the confirmed-fault hold (module docstring, step 5)."""
        if self.faulty_leg is not None:  # isolated this sample: three legs from the next one
            self._alarms = self._consistent = 0
            self._unresolved = False
            return status
        self._alarms = self._alarms + 1 if alarm else 0
        if self._alarms >= self.confirm_samples:
            self._unresolved = True
        if not self._unresolved:
            return status
        if status is not EstimateStatus.OK:  # an alarm, outside the workspace, not converged
            self._consistent = 0
            return status
        self._consistent += 1
        if self._consistent >= self.hold_samples:
            self._unresolved, self._consistent = False, 0
            return status
        return EstimateStatus.FAULT_DETECTED

    def _motion(self, omega: object, dt: object) -> tuple[np.ndarray, float]:
        w = fixed_shape(omega, 3, "omega", "rad/s")
        if dt is None:
            raise InputError("omega needs dt [s] (the time since the previous sample)")
        return w, self._time_step(dt)

    @staticmethod
    def _time_step(dt: object) -> float:
        """``dt`` [s] as a float: InputError for anything but a finite real number > 0 (a bool, a
        string, NaN and inf included: ``float()`` took ``"0.01"`` and ``True``, and a NaN silently
        dropped the prediction)."""
        try:
            h = as_finite_scalar(dt, "dt", "s")
        except InputError as exc:
            raise InputError(f"dt must be a positive time step [s] (a finite real number), got {dt!r}") from exc
        if not h > 0.0:
            raise InputError(f"dt must be a positive time step [s], got {dt!r}")
        return h

    def _missing_channel(self, l: np.ndarray, faulty: int) -> int:
        """The one unusable channel (NaN, inf or <= 0) of a sample the kernel refused, if the other
        three are usable and there is a previous estimate to start from (a missing isolated leg
        counts as that leg); else -1."""
        usable = np.isfinite(l) & (l > 0.0)
        if faulty >= 0:
            usable[faulty] = False
        missing = np.flatnonzero(~usable)
        if not self._has_R or missing.size != 1:
            return -1
        return int(missing[0])

    def _invalid(self) -> Estimate:
        nan33 = np.full((3, 3), np.nan)
        nan33.flags.writeable = False
        return Estimate(
            angles=self.angles,
            method="none",
            status=EstimateStatus.INVALID_INPUT,
            valid=False,
            residual=math.nan,
            parity=math.nan,
            fault_detected=False,
            faulty_leg=self.faulty_leg,
            bias=self.bias,
            iterations=0,
            covariance=nan33,
            protection_level=math.nan,
        )

    def run(self, lengths: object, omega: object = None, dt: float | None = None) -> list[Estimate]:
        """:meth:`update` over a sequence of samples (N, 4) [m]; ``omega`` (N, 3) [rad/s] optional."""
        L, W = sample_sequences(lengths, omega)
        return [self.update(l, None if W is None else W[k], dt) for k, l in enumerate(L)]

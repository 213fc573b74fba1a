"""Fault logic of :class:`~shoulder_opt.estimation.filter.OrientationFilter`: statuses, fault
classes and the per-leg state machine (:func:`track_into`, a numba kernel on the filter's state
vector; :func:`filter_step` runs one whole sample: the EKF step of
:mod:`shoulder_opt.estimation.filter_model`, then the tracker).

Single-fault model: at most one leg is tracked at a time.

1. **Onset.** The kernel's innovation test isolates leg k at the sample where it becomes
   inconsistent with the prediction (``ISOLATED``: the three other legs agree with the prediction,
   every subset containing k does not); the sample is updated from the three others
   (``spike_rejected``) and k is left out while it is *suspect*.
2. **Spike or fault.** A suspect leg consistent again (``y_k^2 / S_kk <= chi2_1(1 - isolation_rate)``)
   on ``CLEAR_SAMPLES`` (2) consecutive samples before ``confirm_samples`` inconsistent ones was a
   spike (readmitted). Otherwise (``fault_isolated`` for
   ``confirm_samples - 1`` samples) it is classified: a reading frozen (bit-identical) over the
   whole suspicion is **stuck** (left out until it moves again and passes ``readmit_samples``
   consistency tests); offsets that scatter by more than five noise levels about their mean are
   **spikes** (the leg is used again); else a **bias**: the mean offset ``l_k - l_k(R_post)`` over the suspicion
   starts the leg's bias state (a random walk of density ``bias_sigma^2``) and the leg is used again,
   bias subtracted.
3. **Drift.** A compensated bias that moves by more than five standard deviations from its start,
   or that is re-isolated with a different value, is a **drift** (random-walk density
   ``drift_sigma^2``). Slow drifts below the per-sample test are found by the sliding-window test
   (:class:`~shoulder_opt.estimation.faults.FaultIsolator`) on the innovation parity of every
   ``window_stride``-th sample, as in
   :class:`~shoulder_opt.estimation.estimator.OrientationEstimator`; the isolated leg's bias starts
   at the window's estimate.
   A two-sided CUSUM on the normalised parity (:func:`~shoulder_opt.estimation.faults.cusum_step`:
   clipped to ``CUSUM_CLIP``, reference ``CUSUM_REF``, capped at ``CUSUM_CAP`` thresholds; threshold
   ``cusum_threshold``) watches for an offset that
   persists below the per-sample test: its alarm holds from the threshold until the CUSUM is back
   at zero, and while it holds with no leg isolated the sample is ``fault_detected`` (the pose
   absorbs the offset, so its covariance is not to be trusted; an alarm that ends with no leg
   named releases the rotation covariance); a leg that becomes suspect in that state is
   a drift that dragged the pose (the rotation covariance is released at once, and it is not
   cleared as a spike); on a compensated bias it means the bias state does not explain the lengths:
   a drift. In that state the prediction is dragged, and its leave-one-out statistics favour the
   leg with the largest ``|n_j|``: the onset test is run against the *shadow pose* instead, the
   pose dead-reckoned with the command from the last sample at which the CUSUM was zero
   (:func:`shadow_isolate`; without a command there is no shadow, and no leg is named during the
   alarm).
4. **Readmission.** A compensated leg re-isolated with an offset consistent with zero (bias gone) is
   readmitted (``readmitted``) and its bias state switched off.
5. **Dropout.** A missing channel (NaN, inf, <= 0) is left out of that sample (``dropout``).
   A three-leg update (a dropout, a suspect or stuck leg left out) whose NIS fails the three-leg
   test (``UNEXPLAINED``: no redundancy left to name a leg) is ``fault_detected``.
6. **Process noise.** A command that is not the motion (a lag, a scale error, leg rates held over
   the sample where the filter integrates the angular velocity) biases the prediction, which the
   filter, trusting its small covariance, follows slowly: its ``ok`` samples leave their
   covariance and, once the innovation test fires, the leave-one-out test blames a healthy leg.
   :func:`process_test` watches the exponentially weighted mean of the pose innovation (the
   four-leg least-squares rotation the innovations ask for; its parity is a separate, independent
   statistic) less what a fault on one leg could explain given the mean parity, and raises the
   process noise where the prediction is biased, lowering it again once it is not.
"""

from __future__ import annotations

import math
from enum import StrEnum

import numba
import numpy as np

from shoulder_opt import so3
from shoulder_opt.estimation import faults as fi
from shoulder_opt.estimation import filter_model as fm
from shoulder_opt.kinematics import legs
from shoulder_opt.kinematics.least_squares import solve_sym3
from shoulder_opt.status import StatusEnum

__all__ = [
    "DONE",
    "EVENTS",
    "TODO_EVENT",
    "TODO_INIT",
    "TODO_JUMP",
    "FilterStatus",
    "SensorFaultClass",
    "filter_step",
    "note_unexplained",
    "track_into",
]

_jit = numba.njit(cache=True, nogil=True, error_model="numpy")


class FilterStatus(StatusEnum, ok=(
    "ok", "initialised", "reinitialised", "readmitted", "spike_rejected", "fault_isolated",
    "bias_compensated", "drift_compensated", "stuck_excluded", "dropout",
)):  # fmt: skip
    """Status of one :meth:`OrientationFilter.update`. ``.ok``: the estimate is a checked filter
    estimate (every status but ``fault_detected`` and ``predicted``).

    - ``ok``: four legs, consistent with the prediction; ``initialised`` / ``reinitialised``: the
      per-sample least squares of four lengths that agree among themselves (the parity test)
      started (restarted after a pose jump) the filter;
    - ``spike_rejected``: one leg inconsistent this sample, left out (three-leg update);
    - ``fault_isolated``: that leg stays inconsistent, left out while the fault is classified (the
      three others consistent with the prediction, as for ``stuck_excluded`` and ``dropout``);
    - ``bias_compensated`` / ``drift_compensated``: its bias is estimated and subtracted (four legs);
    - ``stuck_excluded``: its reading is frozen while the pose moves, left out;
    - ``dropout``: a channel is missing (NaN, inf or <= 0) this sample, three-leg update;
    - ``readmitted``: the leg passed the readmission test and is used again;
    - ``fault_detected`` (not ok): the lengths disagree with the prediction, in this sample or
      persistently (the parity CUSUM), and no single leg explains it (updated from the most
      consistent three legs, or all four, so possibly biased;
      grossly inconsistent lengths, and lengths that disagree among themselves after a pose jump,
      are not used: the prediction is kept; a three-leg update that fails the innovation test is
      ``fault_detected`` too, whatever leg is missing, suspect or stuck; first lengths that
      disagree among themselves do not start the filter: angles NaN, the next sample tries again);
    - ``predicted`` (not ok): fewer than three usable lengths, prediction only.
    """

    OK = "ok"
    INITIALISED = "initialised"
    REINITIALISED = "reinitialised"
    READMITTED = "readmitted"
    SPIKE_REJECTED = "spike_rejected"
    FAULT_ISOLATED = "fault_isolated"
    BIAS_COMPENSATED = "bias_compensated"
    DRIFT_COMPENSATED = "drift_compensated"
    STUCK_EXCLUDED = "stuck_excluded"
    DROPOUT = "dropout"
    FAULT_DETECTED = "fault_detected"
    PREDICTED = "predicted"


class SensorFaultClass(StrEnum):
    """Class of a length-sensor fault (``str`` enum: ``fault == "bias"`` works)."""

    BIAS = "bias"
    DRIFT = "drift"
    STUCK = "stuck"
    SPIKES = "spikes"
    DROPOUT = "dropout"


#: status codes of the kernels: the index in :class:`FilterStatus` (declaration order)
ST_OK, ST_INIT, ST_REINIT, ST_READMITTED, ST_SPIKE, ST_ISOLATED, ST_BIAS, ST_DRIFT = range(8)
ST_STUCK, ST_DROPOUT, ST_DETECTED, ST_PREDICTED = 8, 9, 10, 11
#: fault codes: the index in :class:`SensorFaultClass`, -1 for none
F_NONE, F_BIAS, F_DRIFT, F_STUCK, F_SPIKES, F_DROPOUT = -1, 0, 1, 2, 3, 4
#: events of the tracker's history (``OrientationFilter.history``), by code (0: none)
EVENTS = (
    "", "suspect", "spike_cleared", "classified", "spikes", "readmitted", "window_isolated",
    "process_noise_raised", "process_noise_lowered",
)  # fmt: skip
EV_SUSPECT, EV_CLEARED, EV_CLASSIFIED, EV_SPIKES, EV_READMITTED, EV_WINDOW = 1, 2, 3, 4, 5, 6
EV_RAISED, EV_LOWERED = 7, 8
#: what :func:`filter_step` leaves to the caller: nothing, the first sample (initialise from the
#: per-sample least squares), a pose jump (re-initialise), an event to log
DONE, TODO_INIT, TODO_JUMP, TODO_EVENT = 0, 1, 2, 3
#: tracker phases
_SUSPECT, _STUCK, _COMPENSATED = 1.0, 2.0, 3.0
#: consecutive consistent samples that clear a suspect leg (a spike); a slowly growing fault at the
#: noise edge passes one test now and then
CLEAR_SAMPLES = 2
#: the process-noise test (:func:`process_test`): the factor of one raise and the largest scale (the
#: command's std 100 times ``command_sigma``)
PROCESS_FACTOR, PROCESS_MAX = 4.0, 1e4
#: the shadow pose takes the command's error as white (``command_sigma``, as the filter does) plus
#: a constant of this fraction of ``command_sigma`` over its age: a closed loop's command errors are
#: correlated. 0.3: at 1 kHz with a slowly varying command error of 3 mrad/s RMS, 2 of 12 drift runs
#: named a wrong leg (4 with white errors only, 3 before the shadow); open loop, 2 of 40 drifts
#: stayed unnamed (0 with white errors only, 7 with 0.5)
SHADOW_CORRELATED = 0.3


# ----------------------------------------------------------------- filter adjustments
@_jit
def set_bias(s: np.ndarray, leg: int, value: float, variance: float, density: float) -> None:
    """Start (or restart) estimating the bias of ``leg`` at ``value`` [m] with ``variance`` [m^2]
    and random-walk ``density`` [m^2/s]; the leg is used again."""
    i = 6 + leg
    for j in range(fm.NX):
        s[fm.S_P + fm.NX * i + j] = 0.0
        s[fm.S_P + fm.NX * j + i] = 0.0
    s[fm.S_P + fm.NX * i + i] = variance
    s[fm.S_X + 3 + leg] = value
    s[fm.S_QB + leg] = density
    s[fm.S_EXCL + leg] = 0.0


@_jit
def release_rotation(s: np.ndarray, par: np.ndarray, leg: int) -> None:
    """Add the covariance of the three-leg solution without ``leg`` (-1: the four-leg solution) to
    the rotation covariance, so that the next updates move the pose (dragged by an undetected fault,
    or lagging behind a command that is not the motion) onto the healthy legs."""
    R = s[fm.S_R : fm.S_R + 9].reshape(3, 3)
    ln, J = np.empty(4), np.empty((4, 3))
    legs.jacobian_into(R, par[fm.P_M : fm.P_M + 12].reshape(4, 3), par[fm.P_A : fm.P_A + 12].reshape(4, 3), ln, J)
    C = np.empty((3, 3))
    if not fm.solution_covariance_into(J, par, leg, np.empty(6), C):  # singular here: a generous isotropic term
        sigma = par[fm.P_SIGMA]
        for i in range(3):
            for j in range(3):
                C[i, j] = (sigma / 0.01) ** 2 if i == j else 0.0
    for i in range(3):
        for j in range(3):
            s[fm.S_P + fm.NX * i + j] += C[i, j]


@_jit
def cusum_push(s: np.ndarray, z: float, cap: float) -> float:
    """Add the normalised parity ``z`` of a sample to the filter's two-sided CUSUM
    (:func:`~shoulder_opt.estimation.faults.cusum_step`, each side capped at ``cap``); its value
    ``max(g+, g-)`` [1]."""
    gp, gn = fi.cusum_step(s[fm.T_GPOS], s[fm.T_GNEG], z, cap)
    s[fm.T_GPOS], s[fm.T_GNEG] = gp, gn
    return max(gp, gn)


@_jit
def cusum_reset(s: np.ndarray) -> None:
    """Restart the CUSUM (a fault model was just set up or removed)."""
    s[fm.T_GPOS] = s[fm.T_GNEG] = s[fm.T_ALARM] = 0.0


@_jit
def shadow_reset(s: np.ndarray) -> None:
    """Restart the shadow pose at the filter's pose and rotation covariance."""
    for i in range(9):
        s[fm.S_RS + i] = s[fm.S_R + i]
        s[fm.S_PS + i] = s[fm.S_P + fm.NX * (i // 3) + i % 3]
    s[fm.T_SHADOW], s[fm.T_SAGE] = 1.0, 0.0


@_jit
def shadow_predict(s: np.ndarray, u: np.ndarray, has_u: bool, par: np.ndarray, ws: np.ndarray) -> None:
    """Dead-reckon the shadow pose over one sample with the command ``u`` [rad/s]:
    ``R_s <- exp(u h) R_s``, ``P_s <- E P_s E^T + (scale var_u h^2 + var_c ((age + h)^2 - age^2)) I``:
    the command's error white (``var_u``, as in the filter) plus a constant over the shadow's age
    (``var_c = (SHADOW_CORRELATED command_sigma)^2``, whose integral's variance grows with the age
    squared); the white part times the filter's process-noise scale (the white equivalent of the
    command's error that the process-noise test found; scaling the correlated part too double
    counts it: the shadow then named none of 12 drifts under a slowly varying 3 mrad/s command error
    at 1 kHz, against 11 of 12 right and none wrong). Without a command it is no longer valid.
    ``ws``: scratch, 3 rows."""
    if s[fm.T_SHADOW] != 1.0:
        return
    if not has_u:
        s[fm.T_SHADOW] = 0.0
        return
    h = par[fm.P_DT]
    E, T = ws[0:3, 0:3], ws[0:3, 3:6]
    so3.exp_into(u[0] * h, u[1] * h, u[2] * h, E)
    Rs = s[fm.S_RS : fm.S_RS + 9].reshape(3, 3)
    Ps = s[fm.S_PS : fm.S_PS + 9].reshape(3, 3)
    so3.matmul3_into(E, Rs, T)
    Rs[:, :] = T
    so3.matmul3_into(E, Ps, T)
    age = s[fm.T_SAGE]
    q = s[fm.T_SCALE] * par[fm.P_VAR_U] * h * h + par[fm.P_VAR_C] * (2.0 * age * h + h * h)
    s[fm.T_SAGE] = age + h
    for i in range(3):
        for j in range(3):
            Ps[i, j] = T[i, 0] * E[j, 0] + T[i, 1] * E[j, 1] + T[i, 2] * E[j, 2] + (q if i == j else 0.0)


@_jit
def shadow_isolate(s: np.ndarray, par: np.ndarray, ws: np.ndarray) -> int:
    """The leg that the onset test isolates against the shadow pose instead of the prediction (the
    leave-one-out statistics of :func:`~shoulder_opt.estimation.filter_model.step_into`), or -1:
    none decisively, or no valid shadow. ``ws``: scratch, 6 rows."""
    if s[fm.T_SHADOW] != 1.0:
        return -1
    Rs = s[fm.S_RS : fm.S_RS + 9].reshape(3, 3)
    Ps = s[fm.S_PS : fm.S_PS + 9].reshape(3, 3)
    J, JP, S = ws[0:4, 0:3], ws[0:4, 3:6], ws[0:4, 6:10]
    ln, y, A, loo = ws[4, 0:4], ws[4, 4:8], ws[5, 0:6], ws[5, 6:10]
    legs.jacobian_into(Rs, par[fm.P_M : fm.P_M + 12].reshape(4, 3), par[fm.P_A : fm.P_A + 12].reshape(4, 3), ln, J)
    for i in range(4):
        y[i] = s[fm.S_L + i] - ln[i]
        for j in range(3):
            JP[i, j] = J[i, 0] * Ps[0, j] + J[i, 1] * Ps[1, j] + J[i, 2] * Ps[2, j]
    for i in range(4):
        for j in range(4):
            S[i, j] = JP[i, 0] * J[j, 0] + JP[i, 1] * J[j, 1] + JP[i, 2] * J[j, 2]
        S[i, i] += par[fm.P_VAR + i]
    kbest, best, second = fm.leave_one_out_into(S, y, A, loo)
    return kbest if fm.isolates(best, second, par) else -1


@_jit
def note_unexplained(s: np.ndarray) -> None:
    """Count a sample whose lengths no single-leg fault and no pose explain (kept out of the update
    by the filter's re-initialisation)."""
    s[fm.T_SAMPLE] += 1.0
    s[fm.T_UNEXPL] = s[fm.T_SAMPLE]


@_jit
def ewma_reset(s: np.ndarray) -> None:
    """Restart the process-noise test's weighted means (the prediction they describe is gone)."""
    for i in range(3):
        s[fm.S_EW + i] = 0.0
    for i in range(9):
        s[fm.S_EWM + i] = 0.0
    s[fm.T_EWZ] = s[fm.T_EWMZ] = 0.0


@_jit
def process_test(s: np.ndarray, par: np.ndarray, out: np.ndarray, A: np.ndarray) -> None:
    """Adapt the process noise to the prediction's bias (module docstring, 6.). Exponentially
    weighted means (factor ``beta``) of the pose innovation ``d`` (3,) and of the parity ``z``,
    with their exact covariances (the innovations of a consistent filter are white; the compensated
    biases' covariance included), give ``T_d = d_bar^T M^-1 d_bar`` (~ chi2_3) and
    ``T_z = z_bar^2 / m_z`` (~ chi2_1). In one sample, a fault of any size on one leg k with the
    pose dragged along its own direction by a fraction in [0, 2] of it has ``T_d <= rho_k T_z``
    (``O_RHO``: the largest ``rho_k``); over the weighted means the pose moves and it holds only
    approximately (in a review's fault fuzz with an exact command ``D`` reached 23.9, below the
    default threshold 30). So ``D = T_d - rho T_z`` at the threshold is a prediction bias that no
    sensor fault explains: the command (or the motion model) is not the motion. Then the
    process-noise scale is multiplied by ``PROCESS_FACTOR`` (at most ``PROCESS_MAX``), the rotation
    covariance released by one four-leg solution's covariance and the means restarted; the scale
    is halved after ``P_ADAPT_HOLD`` consecutive samples with ``D`` below half the threshold. At
    the cap the covariance is released but no raise is logged. Not
    while the parity CUSUM is in alarm or a leg is suspect or stuck (a sensor fault is being
    handled), nor on a sample without four legs or next to a leg without parity (``rho`` inf).
    ``A``: scratch (6,)."""
    h = par[fm.P_ADAPT]
    if not (h < math.inf and math.isfinite(out[fm.O_PARITY]) and math.isfinite(out[fm.O_DHAT])):
        return
    if s[fm.T_ALARM] == 1.0 or (s[fm.T_LEG] >= 0.0 and s[fm.T_PHASE] != _COMPENSATED):
        ewma_reset(s)
        s[fm.T_QUIET] = 0.0
        return
    beta = par[fm.P_BETA]
    c = 1.0 - beta
    for i in range(3):
        s[fm.S_EW + i] = c * s[fm.S_EW + i] + beta * out[fm.O_DHAT + i]
    for i in range(9):
        s[fm.S_EWM + i] = c * c * s[fm.S_EWM + i] + beta * beta * out[fm.O_DCOV + i]
    s[fm.T_EWZ] = c * s[fm.T_EWZ] + beta * out[fm.O_PARITY]
    s[fm.T_EWMZ] = c * c * s[fm.T_EWMZ] + beta * beta * out[fm.O_ZVAR]
    rho = out[fm.O_RHO]
    if not rho < math.inf:
        return
    M = s[fm.S_EWM : fm.S_EWM + 9]
    A[0], A[1], A[2], A[3], A[4], A[5] = M[0], M[1], M[2], M[4], M[5], M[8]
    e0, e1, e2 = s[fm.S_EW], s[fm.S_EW + 1], s[fm.S_EW + 2]
    ok, x0, x1, x2 = solve_sym3(A, e0, e1, e2, True)
    if not ok:
        return
    D = e0 * x0 + e1 * x1 + e2 * x2 - rho * s[fm.T_EWZ] ** 2 / s[fm.T_EWMZ]
    scale = s[fm.T_SCALE]
    if D >= h:
        s[fm.T_SCALE] = min(PROCESS_MAX, scale * PROCESS_FACTOR)
        release_rotation(s, par, -1)  # the pose lagged behind the lengths: let it catch up
        for i in range(9):
            out[fm.O_COV + i] = s[fm.S_P + fm.NX * (i // 3) + i % 3]
        ewma_reset(s)
        s[fm.T_QUIET] = 0.0
        if s[fm.T_SCALE] > scale:  # (at the cap: released, not raised)
            out[fm.O_EVENT], out[fm.O_EV_LEG], out[fm.O_EV_FAULT] = EV_RAISED, -1.0, F_NONE
        return
    if D >= 0.5 * h or scale == 1.0:
        s[fm.T_QUIET] = 0.0
        return
    s[fm.T_QUIET] += 1.0
    if s[fm.T_QUIET] >= par[fm.P_ADAPT_HOLD]:
        s[fm.T_SCALE] = max(1.0, 0.5 * scale)
        s[fm.T_QUIET] = 0.0
        out[fm.O_EVENT], out[fm.O_EV_LEG], out[fm.O_EV_FAULT] = EV_LOWERED, -1.0, F_NONE


# --------------------------------------------------------------------------- tracker
@_jit
def _log(s: np.ndarray, out: np.ndarray, event: int, leg: int) -> None:
    out[fm.O_EVENT], out[fm.O_EV_LEG], out[fm.O_EV_FAULT] = event, leg, s[fm.T_FAULT]


@_jit
def _suspect(s: np.ndarray, par: np.ndarray, out: np.ndarray, k: int, x: float, rebias: bool) -> None:
    s[fm.T_LEG], s[fm.T_PHASE], s[fm.T_COUNT], s[fm.T_REBIAS] = k, _SUSPECT, 1.0, 1.0 if rebias else 0.0
    s[fm.S_OFF] = out[fm.O_POST + k] + out[fm.O_BIAS + k]
    s[fm.T_NOFF] = 1.0
    s[fm.T_FROZEN], s[fm.T_CLEAN], s[fm.T_LAST] = 1.0, 0.0, x
    s[fm.T_GSUS] = s[fm.T_ALARM]
    if s[fm.T_GSUS] == 1.0:
        release_rotation(s, par, k)  # the fault grew before the test saw it: the pose was dragged
        for i in range(9):  # this sample's covariance: the released one
            out[fm.O_COV + i] = s[fm.S_P + fm.NX * (i // 3) + i % 3]
    s[fm.S_EXCL + k] = 1.0
    _log(s, out, EV_SUSPECT, k)


@_jit
def _compensated_status(s: np.ndarray) -> int:
    return ST_BIAS if s[fm.T_FAULT] == F_BIAS else ST_DRIFT


@_jit
def _readmit(s: np.ndarray, iso: np.ndarray, par: np.ndarray, out: np.ndarray, k: int) -> tuple[int, int, int]:
    set_bias(s, k, 0.0, 0.0, 0.0)
    cusum_reset(s)
    _log(s, out, EV_READMITTED, k)
    s[fm.T_LEG], s[fm.T_FAULT], s[fm.T_PHASE] = -1.0, F_NONE, 0.0
    if par[fm.P_WINDOW] == 1.0:
        fi.isolator_reset(iso)
    return ST_READMITTED, F_NONE, -1


@_jit
def _classify(s: np.ndarray, iso: np.ndarray, par: np.ndarray, out: np.ndarray, k: int) -> tuple[int, int, int]:
    n = int(s[fm.T_NOFF])
    mean = 0.0
    for i in range(n):
        mean += s[fm.S_OFF + i]
    mean /= n
    var_k = par[fm.P_VAR + k]
    var = 2.0 * var_k / n
    rebias = s[fm.T_REBIAS] == 1.0
    if s[fm.T_FROZEN] == 1.0:
        if rebias:
            set_bias(s, k, 0.0, 0.0, 0.0)
            s[fm.S_EXCL + k] = 1.0
        s[fm.T_PHASE], s[fm.T_FAULT], s[fm.T_OKRUN] = _STUCK, F_STUCK, 0.0
        _log(s, out, EV_CLASSIFIED, k)
        return ST_STUCK, F_STUCK, k
    spread = 0.0
    for i in range(n):
        spread = max(spread, abs(s[fm.S_OFF + i] - mean))
    if spread > 5.0 * math.sqrt(2.0 * var_k):
        # offsets that no single bias explains (outliers of both signs): spikes, rejected
        s[fm.S_EXCL + k] = 0.0
        _log(s, out, EV_SPIKES, k)
        if rebias:
            s[fm.T_PHASE] = _COMPENSATED
        else:
            s[fm.T_LEG], s[fm.T_PHASE], s[fm.T_FAULT] = -1.0, 0.0, F_NONE
        return ST_SPIKE, F_SPIKES, k
    if rebias and abs(mean) <= 4.0 * math.sqrt(var):
        return _readmit(s, iso, par, out, k)
    cusum_reset(s)
    if rebias or s[fm.T_GSUS] == 1.0:
        # a compensated bias that changed (a drift, or a new bias: the drift covers both), or an
        # offset that grew below the per-sample test before it was isolated: a drift that dragged
        # the pose (its start value is the last offset, measured against the dragged pose)
        set_bias(s, k, s[fm.S_OFF + n - 1], var_k, par[fm.P_QDRIFT])
        if not s[fm.T_GSUS] == 1.0:  # (else released at the suspicion)
            release_rotation(s, par, k)
        s[fm.T_PHASE], s[fm.T_FAULT] = _COMPENSATED, F_DRIFT
        _log(s, out, EV_CLASSIFIED, k)
        return ST_DRIFT, F_DRIFT, k
    set_bias(s, k, mean, var, par[fm.P_QBIAS])
    if s[fm.T_SAMPLE] - s[fm.T_UNEXPL] <= 2 * par[fm.P_CONFIRM] + 10:
        release_rotation(s, par, k)  # the fault grew before it was isolated: the pose was dragged
    s[fm.T_B0], s[fm.T_V0] = mean, var
    s[fm.T_PHASE], s[fm.T_FAULT] = _COMPENSATED, F_BIAS
    _log(s, out, EV_CLASSIFIED, k)
    return ST_BIAS, F_BIAS, k


@_jit
def _on_suspect(
    s: np.ndarray, iso: np.ndarray, par: np.ndarray, out: np.ndarray, k: int, x: float
) -> tuple[int, int, int]:
    fault = int(s[fm.T_FAULT])
    if not (x > 0.0 and x < math.inf):
        return ST_DROPOUT, F_DROPOUT, k
    grown = s[fm.T_GSUS] == 1.0
    # a fault that grew before it was isolated is no spike (and the rotation covariance released at
    # the suspicion makes the leg look consistent): it waits for its classification
    if out[fm.O_NIS_LEG + k] <= par[fm.P_T_LEG] and not grown:
        s[fm.T_CLEAN] += 1.0
        if s[fm.T_CLEAN] < CLEAR_SAMPLES:
            return ST_ISOLATED, fault, k
        # consistent again: the outlier was a spike (or a short burst): use the leg again
        s[fm.S_EXCL + k] = 0.0
        _log(s, out, EV_CLEARED, k)
        if s[fm.T_REBIAS] == 1.0:
            s[fm.T_PHASE] = _COMPENSATED
            return _compensated_status(s), fault, k
        s[fm.T_LEG], s[fm.T_PHASE], s[fm.T_FAULT] = -1.0, 0.0, F_NONE
        return ST_OK, F_NONE, -1
    s[fm.T_CLEAN] = 0.0
    s[fm.T_COUNT] += 1.0
    n = int(s[fm.T_NOFF])
    s[fm.S_OFF + n] = out[fm.O_POST + k] + out[fm.O_BIAS + k]
    s[fm.T_NOFF] = n + 1
    if x != s[fm.T_LAST]:
        s[fm.T_FROZEN] = 0.0
    s[fm.T_LAST] = x
    if s[fm.T_COUNT] < par[fm.P_CONFIRM]:
        return ST_ISOLATED, fault, k
    return _classify(s, iso, par, out, k)


@_jit
def _window(s: np.ndarray, iso: np.ndarray, par: np.ndarray, out: np.ndarray) -> int:
    """Feed the sliding-window isolation with this sample's parity; the leg it isolates, or -1."""
    z = out[fm.O_PARITY]
    if not math.isfinite(z):
        return -1
    item = np.empty(fi.I_ROW)
    item[8] = s[fm.T_SAMPLE]
    for i in range(4):
        a = out[fm.O_A + i]
        if not math.isfinite(a):
            return -1
        item[i] = z / a if a != 0.0 else 0.0
        item[4 + i] = a
    fi.isolator_push(iso, item)
    leg, bias, _, _ = fi.isolator_decide(iso, True)
    if leg < 0:
        return -1
    fi.isolator_reset(iso)
    cusum_reset(s)
    v = par[fm.P_VAR + leg]
    set_bias(s, leg, bias, v, par[fm.P_QBIAS])
    release_rotation(s, par, leg)
    s[fm.T_LEG], s[fm.T_PHASE], s[fm.T_FAULT] = leg, _COMPENSATED, F_BIAS
    s[fm.T_B0], s[fm.T_V0] = bias, v
    _log(s, out, EV_WINDOW, leg)
    return leg


@_jit
def track_into(
    s: np.ndarray, iso: np.ndarray, par: np.ndarray, out: np.ndarray, code: int, ws: np.ndarray
) -> tuple[int, int, int]:
    """``(status, fault, faulty leg)`` codes of a sample after the EKF step ``code`` (module
    docstring); adjusts the filter state ``s`` (exclusions, bias states) and notes an event in
    ``out``. ``ws``: scratch of the shadow pose, 6 rows."""
    s[fm.T_SAMPLE] += 1.0
    k, fault = int(s[fm.T_LEG]), int(s[fm.T_FAULT])
    if code == fm.PREDICTED:
        return ST_PREDICTED, fault, k
    if code == fm.GROSS_OUTLIER:
        s[fm.T_UNEXPL] = s[fm.T_SAMPLE]
        return ST_DETECTED, fault, k
    missing = -1
    for i in range(4):
        if not (s[fm.S_L + i] > 0.0 and s[fm.S_L + i] < math.inf):
            missing = i
    phase = s[fm.T_PHASE]
    # the parity CUSUM, on the samples whose four legs entered the update as healthy or compensated
    # (not while a leg is suspect or stuck, and not on a sample that isolated a leg)
    z = out[fm.O_PARITY]
    h = par[fm.P_CUSUM]
    if (code == fm.UPDATED or code == fm.UNEXPLAINED) and math.isfinite(z) and (k < 0 or phase == _COMPENSATED):
        g = cusum_push(s, z, fi.CUSUM_CAP * h)
        if g >= h:
            s[fm.T_ALARM] = 1.0
        elif g == 0.0:
            if s[fm.T_ALARM] == 1.0 and k < 0:
                # the offset ended without a leg named: the pose it dragged has a covariance that
                # does not cover the drag; release it by one four-leg solution's covariance
                release_rotation(s, par, -1)
                for i in range(9):
                    out[fm.O_COV + i] = s[fm.S_P + fm.NX * (i // 3) + i % 3]
            s[fm.T_ALARM] = 0.0
            if k < 0:
                shadow_reset(s)  # nothing accumulating: the pose is clean, the shadow restarts here
    # an alarm holds from the threshold until the CUSUM is back at zero (no flicker at the threshold)
    persistent = s[fm.T_ALARM] == 1.0
    if k < 0:
        if code == fm.ISOLATED:
            j = int(out[fm.O_LEG])
            if persistent:
                # after a persistent offset the prediction is dragged, and its leave-one-out
                # statistics favour the leg with the largest |n_j|: the shadow pose decides (no
                # shadow without a command: no leg is named then)
                j = shadow_isolate(s, par, ws)
                if j < 0:
                    s[fm.T_UNEXPL] = s[fm.T_SAMPLE]
                    return ST_DETECTED, F_NONE, -1
            _suspect(s, par, out, j, s[fm.S_L + j], False)
            return ST_SPIKE, F_SPIKES, j
        window_sample = par[fm.P_WINDOW] == 1.0 and s[fm.T_SAMPLE] % par[fm.P_STRIDE] == 0.0
        if persistent:
            s[fm.T_UNEXPL] = s[fm.T_SAMPLE]
            j = shadow_isolate(s, par, ws) if missing < 0 else -1
            if j >= 0:  # the leg that the shadow pose isolates: left out from the next sample
                _suspect(s, par, out, j, s[fm.S_L + j], False)
            elif missing < 0 and window_sample:
                # the window's test works on the parity alone, which the drag does not bias: it
                # can name the leg without a shadow (no command); it releases the rotation
                found = _window(s, iso, par, out)
                if found >= 0:
                    return ST_DETECTED, F_BIAS, found  # this sample's pose is the dragged one
            return ST_DETECTED, F_NONE, j  # this sample's update used all four legs
        if missing >= 0 and code == fm.UPDATED:
            return ST_DROPOUT, F_DROPOUT, missing
        # (a dropout whose three legs fail the innovation test, UNEXPLAINED, falls through to
        # fault_detected: the window needs the parity, which a missing leg leaves NaN)
        if window_sample:
            found = _window(s, iso, par, out)
            if found >= 0:
                return ST_BIAS, F_BIAS, found
        if code == fm.UPDATED and not persistent:
            return ST_OK, F_NONE, -1
        # an inconsistency no single leg explains, this sample or persistently over many (a
        # parity offset below the per-sample test: a slow drift absorbed into the pose)
        s[fm.T_UNEXPL] = s[fm.T_SAMPLE]
        return ST_DETECTED, F_NONE, -1
    # while a leg is suspect or stuck the update uses the three others (``code`` UNEXPLAINED: they
    # fail the innovation test, nothing is left to explain it): fault_detected, as below
    if phase == _SUSPECT:
        status, fault, leg = _on_suspect(s, iso, par, out, k, s[fm.S_L + k])
        if code == fm.UNEXPLAINED:
            s[fm.T_UNEXPL] = s[fm.T_SAMPLE]
            return ST_DETECTED, fault, leg
        return status, fault, leg
    if phase == _STUCK:
        if code == fm.UNEXPLAINED:
            # no evidence for readmission either: the prediction the leg is tested against is in doubt
            s[fm.T_OKRUN] = 0.0
            s[fm.T_UNEXPL] = s[fm.T_SAMPLE]
            return ST_DETECTED, F_STUCK, k
        consistent = out[fm.O_NIS_LEG + k] <= par[fm.P_T_LEG]
        moved = s[fm.S_L + k] != s[fm.S_PREV + k]
        s[fm.T_OKRUN] = s[fm.T_OKRUN] + 1.0 if (consistent and moved) else 0.0
        if s[fm.T_OKRUN] >= par[fm.P_READMIT]:
            return _readmit(s, iso, par, out, k)
        return ST_STUCK, F_STUCK, k
    # compensated bias / drift
    if code == fm.ISOLATED:
        j = int(out[fm.O_LEG])
        if j == k:
            _suspect(s, par, out, k, s[fm.S_L + k], True)
        return ST_SPIKE, F_SPIKES, j
    if fault == F_BIAS:
        b = out[fm.O_BIAS + k]
        pk = s[fm.S_P + fm.NX * (6 + k) + 6 + k]
        if persistent or abs(b - s[fm.T_B0]) > 5.0 * math.sqrt(s[fm.T_V0] + pk):
            # the bias moved (five standard deviations from its start, or a persistent parity
            # the compensated bias does not explain): a drift
            set_bias(s, k, b, max(pk, par[fm.P_VAR + k]), par[fm.P_QDRIFT])
            release_rotation(s, par, k)
            cusum_reset(s)
            persistent = False
            s[fm.T_FAULT] = F_DRIFT
            _log(s, out, EV_CLASSIFIED, k)
    if code == fm.UNEXPLAINED or persistent:
        s[fm.T_UNEXPL] = s[fm.T_SAMPLE]
        return ST_DETECTED, int(s[fm.T_FAULT]), k
    if missing >= 0:
        return ST_DROPOUT, F_DROPOUT, missing
    return _compensated_status(s), int(s[fm.T_FAULT]), k


@_jit
def filter_step(
    lm: np.ndarray, u: np.ndarray, has_u: bool, s: np.ndarray, iso: np.ndarray, par: np.ndarray, out: np.ndarray
) -> int:
    """One filter sample: the lengths ``lm`` (4,) [m], the command ``u`` (3,) [rad/s] when
    ``has_u`` (a non-finite entry: ignored), on the state vector ``s``, the window ``iso`` and the
    parameters ``par``: the EKF step, then (unless a pose jump, ``JUMP``: the caller
    re-initialises) the fault tracker. Fills ``out`` (``OUT_LEN``); returns what is left to the
    caller (``DONE``, ``TODO_INIT``: not started, nothing computed; ``TODO_JUMP``; ``TODO_EVENT``)."""
    if s[fm.S_STARTED] == 0.0:
        return TODO_INIT
    for i in range(4):
        s[fm.S_L + i] = lm[i]
    m, a = par[fm.P_M : fm.P_M + 12].reshape(4, 3), par[fm.P_A : fm.P_A + 12].reshape(4, 3)
    R, P = s[fm.S_R : fm.S_R + 9].reshape(3, 3), s[fm.S_P : fm.S_P + 100].reshape(fm.NX, fm.NX)
    ws = s[fm.S_WS : fm.S_OFF].reshape(fm.W_ROWS, fm.NX)
    has_u = has_u and math.isfinite(u[0]) and math.isfinite(u[1]) and math.isfinite(u[2])
    x = s[fm.S_X : fm.S_X + 7]
    shadow_predict(s, u, has_u, par, ws[fm.W_SHADOW : fm.W_SHADOW + 3])
    code = fm.step_into(
        lm, u, has_u, R, x, P, s[fm.S_EXCL : fm.S_EXCL + 4], s[fm.S_QB : fm.S_QB + 4], s[fm.T_SCALE], par, m, a, out, ws
    )
    out[fm.O_EVENT], out[fm.O_EV_LEG], out[fm.O_EV_FAULT] = 0.0, -1.0, F_NONE
    out[fm.O_SAMPLE] = s[fm.T_SAMPLE] + 1.0
    if code == fm.JUMP:
        out[fm.O_STATUS], out[fm.O_FAULT], out[fm.O_FLEG] = ST_DETECTED, s[fm.T_FAULT], s[fm.T_LEG]
        return TODO_JUMP
    status, fault, leg = track_into(s, iso, par, out, code, ws[fm.W_SHADOW + 3 : fm.W_ROWS])
    out[fm.O_STATUS], out[fm.O_FAULT], out[fm.O_FLEG] = status, fault, leg
    if (code == fm.UPDATED or code == fm.UNEXPLAINED) and out[fm.O_EVENT] == 0.0:
        process_test(s, par, out, ws[fm.W_SHADOW + 3, 0:6])  # (the tracker's scratch, free again)
    for i in range(4):
        s[fm.S_PREV + i] = lm[i]
    return DONE if out[fm.O_EVENT] == 0.0 else TODO_EVENT

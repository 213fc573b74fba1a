"""Controllers of the physical plant: the allocation cascade and the independent-servo baseline.

Allocation cascade (every control sample ``dt``, default 1 ms; the MPC every ``mpc_every`` samples):

1. pose observer: Gauss-Newton on the four measured lengths from the predicted pose, then a
   third-order (extended-state) SO(3) observer ``R <- exp(l1 e) R_pred``, ``omega <- omega_pred +
   l2 e``, ``d <- d + l3 e`` with ``e = log(R_meas R_pred^T)`` (poles of ``(s^2 + 2 zeta w_o s +
   w_o^2)(s + w_d)``); the prediction's input is the angular acceleration that the forces
   measured by the pressure sensors give (Euler's equation; not the commanded one, which would
   let the observer believe its own feedback) plus ``d``; with a locked leg the constrained Euler
   equation, and ``omega`` is kept on ``J_i omega = 0`` (in the inertia's metric);
2. MPC (:class:`~shoulder_opt.mpc.TrackingMPC`, e.g. 100 Hz) on the estimate: its plan
   ``omega_0, omega_1`` is interpolated linearly over the MPC sample, ``R_d`` integrates it from
   the estimate at the MPC sample;
3. computed torque plus SO(3) PD: ``alpha_c = alpha_d + k_R log(R_d R^T) + k_w (omega_d - omega)``,
   ``tau = PlatformDynamics.torque(angles, omega, alpha_c)``;
4. :class:`~shoulder_opt.allocation.ForceAllocator` (preload objective) -> leg forces ``f_d``;
5. per-leg force control: the force rate ``fdot_ref = w_f (e + w_i int e)``, ``e = f_d - f_m``
   (``f_m`` the force from the measured chamber pressures minus the friction model), and the spool
   that gives ``fdot_ref`` at the measured pressures, the leg's length and its estimated rate
   (the continuity equations with the orifice law inverted exactly, :func:`spool_for_force_rate`:
   the load-flow feed-forward ``A ldot`` is part of the inversion), so that ``w_f`` is the
   force-loop bandwidth whatever the spool's operating point; anti-windup on the integral.

Independent servos (the baseline): per leg, ``Q = A (ldot_r + k_p e + k_i int e)`` with
``e = l_r - l_m``, ``l_r`` / ``ldot_r`` from the inverse kinematics of the reference, turned into
a spool command like the feed-forward above.

Fault monitor (cascade only): residuals of what the controller knows -

* momentum residual ``r`` (a generalised-momentum observer, bandwidth ``k_o``) estimates the torque
  the measured leg forces do not explain; a locked leg (``stuck``) or a biased pressure sensor
  shows up as ``r`` along one leg's Jacobian row ``J_i``; the leg whose row fits is isolated;
* the piston rate each chamber's continuity implies (:func:`implied_rates`): a locked leg does not
  move although the plan moves it (both chambers say so); a biased sensor makes one chamber's
  reading step in one sample (the two chambers disagree by that step), and the step is the bias.
  A lock steps neither chamber, so no step is never read as a bias: a leg isolated by ``r``
  without a step stays a suspect, held as locked (its rate the one its chambers measure, no
  acceleration along its row in the estimate's prediction and the command), until the plan has
  moved it enough to tell a lock (it did not move) from no fault (it moved);
* force residual ``f_d - f_m`` (low-passed): a limp leg cannot build its force;
* continuity residual: the flow the valve model passes minus the piston displacement minus the
  compressibility term: a leaking cylinder.

On detection: stuck and limp legs leave the allocator (``failed=``, set-point 0; a locked leg's
valve closed) and the MPC (``set_leg_failure``: stuck ``J_i omega = 0``, limp removed); with a lock
the working legs keep the preload through the null vector (the lock takes any force along its
leg); a sensor bias is subtracted from that chamber's reading; a leak is flagged only (the leg's
force loop makes up the leaking flow).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any

import numba
import numpy as np

from shoulder_opt import so3
from shoulder_opt.allocation import AllocationSpec, ForceAllocator
from shoulder_opt.dynamics import PlatformDynamics, torque_into
from shoulder_opt.errors import ControlError
from shoulder_opt.hydraulics import (
    P_AA,
    P_AP,
    P_BETA,
    P_CL,
    P_KV,
    P_PS,
    P_PT,
    HydraulicLeg,
    chamber_volumes,
    leg_forces,
    spool_means,
    valve_flows,
)
from shoulder_opt.kinematics import HydraulicShoulder, legs
from shoulder_opt.mpc import TrackingMPC
from shoulder_opt.trajectories import Trajectory

__all__ = ["AllocationCascade", "CascadeGains", "ControlOutput", "IndependentServos", "ServoGains"]

_MIN_DP = 2.0e5  # smallest pressure drop used to invert the orifice law [Pa]
_SPOOL_SUBSTEPS = 8  # steps of the controller's valve model per control sample


def _positive(value: float, name: str, unit: str) -> float:
    v = float(value)
    if not (v > 0 and math.isfinite(v)):
        raise ControlError(f"{name} must be positive and finite [{unit}], got {value!r}")
    return v


def _gain(default: float, unit: str) -> Any:
    """A positive gain field of ``default`` in ``unit`` (checked in ``__post_init__``)."""
    return field(default=default, metadata={"unit": unit})


def _check_gains(gains: Any) -> None:
    """Every :func:`_gain` field of the frozen dataclass ``gains`` positive and finite, as float."""
    for f in fields(gains):
        if "unit" in f.metadata:
            value = _positive(getattr(gains, f.name), f"{type(gains).__name__}.{f.name}", f.metadata["unit"])
            object.__setattr__(gains, f.name, value)


@dataclass(frozen=True)
class CascadeGains:
    """Gains of the allocation cascade (defaults tuned for the default geometry, cylinders and a
    5 kg payload; see ``docs/physical_plant.md``).

    Attributes:
        attitude_bandwidth: ``w_c`` of the SO(3) PD [rad/s]: ``k_R = w_c^2``, ``k_w = 2 zeta_c w_c``
            (below the force loops' ``w_f``; 80 before the force loops were inverted exactly).
        attitude_damping: ``zeta_c`` [1].
        force_bandwidth: ``w_f`` of the per-leg force loops [rad/s] (``fdot = w_f (e + w_i int e)``;
            on the issue's scenario 400 rad/s goes unstable, 300 works with less margin).
        force_integral: ``w_i`` of their integral action [rad/s].
        observer_bandwidth: ``w_o`` of the pose observer [rad/s] (damping 0.8).
        disturbance_bandwidth: ``w_d`` of its disturbance state [rad/s]: the angular acceleration
            the measured forces do not explain (a lock's reaction, a biased sensor, friction).
        preload: allocator preload set-point [N] (every working leg pushes at least this).
        momentum_bandwidth: ``k_o`` of the momentum residual [1/s].
        torque_threshold: momentum residual that flags a locked leg / sensor bias [N m].
        force_threshold: force residual that flags a limp leg [N] (with both of its chambers
            below 15 % of supply pressure).
        leak_threshold: continuity residual that flags a leaking cylinder [m^3/s].
        leak_coefficient: leakage coefficient beyond the model's, fitted to the continuity residual
            against the chambers' pressure difference, that flags a leaking cylinder [m^3/(s Pa)]
            (catches a leak where the pressure difference, and so the leaking flow, is small; a
            faulty cylinder's default ``fault_leakage`` is 2e-11), when the flow the fit explains
            (coefficient x RMS pressure difference) also exceeds ``leak_fit_flow`` [m^3/s] (a
            healthy cylinder's stays below 1.0e-6 on the issue's scenario).
        confirm_time: a residual must stay above its threshold this long [s].
        stuck_window: a leg whose row fits the torque residual (a suspect) is decided at least this
            long [s] after the onset: locked when the plan moved it more than ``stuck_motion`` [m]
            and it moved (the motion both its chambers' pressures imply) less than a third of that
            (of the legs whose rows fit, only that one; near-parallel rows both stop, and then the
            one that stopped exactly: every other moved 3x its share and 0.1 ``stuck_motion`` more); a
            biased pressure sensor when the two chambers' continuity disagreed around the onset by
            a step of more than ``bias_step``; no fault of that leg when it moved more than
            ``stuck_motion`` and 0.6 of the plan's motion. Otherwise it stays a suspect (no command
            along its row) until the evidence tells.
        stuck_motion: see ``stuck_window`` [m].
        bias_step: see ``stuck_window`` [Pa] (a sensor's reading jumped in one sample: the bias is
            that step; a lock steps neither chamber).
        feedforward: leg rate of the flow feed-forward ``Q = A ldot``: ``"measured"`` (``J omega``
            of the observer, the default) or ``"planned"`` (``J omega_d``).
        continuity: the allocator's weight on ``|f - f_prev|^2`` [1] (>= 0; smooths active-set switches).
        lock_rate: a leg the plan moved faster than this [m/s] whose two chambers' continuity both
            imply less than half of that motion in one sample is locked (no wait for the
            torque residual; if there is one, it must lie along the leg's Jacobian row).
        replan_distance: the MPC plans from the desired pose ``R_d``; when ``R_d`` and the
            estimate are further apart than this [rad], ``R_d`` restarts from the estimate.
    """

    attitude_bandwidth: float = _gain(140.0, "rad/s")
    attitude_damping: float = _gain(0.9, "1")
    force_bandwidth: float = _gain(250.0, "rad/s")
    force_integral: float = _gain(30.0, "rad/s")
    observer_bandwidth: float = _gain(60.0, "rad/s")
    disturbance_bandwidth: float = _gain(10.0, "rad/s")
    preload: float = _gain(200.0, "N")
    momentum_bandwidth: float = _gain(100.0, "1/s")
    torque_threshold: float = _gain(4.0, "N m")
    force_threshold: float = _gain(120.0, "N")
    leak_threshold: float = _gain(4.0e-6, "m^3/s")
    leak_coefficient: float = _gain(4.5e-12, "m^3/(s Pa)")
    leak_fit_flow: float = _gain(1.5e-6, "m^3/s")
    confirm_time: float = _gain(0.005, "s")
    stuck_window: float = _gain(0.002, "s")
    stuck_motion: float = _gain(0.15e-3, "m")
    bias_step: float = _gain(2.0e5, "Pa")
    feedforward: str = "measured"
    continuity: float = 0.0
    replan_distance: float = _gain(0.035, "rad")
    lock_rate: float = _gain(0.03, "m/s")

    def __post_init__(self) -> None:
        if self.feedforward not in ("planned", "measured"):
            raise ControlError(f"CascadeGains.feedforward must be 'planned' or 'measured', got {self.feedforward!r}")
        _check_gains(self)
        rho = float(self.continuity)
        if not (rho >= 0 and math.isfinite(rho)):
            raise ControlError(f"CascadeGains.continuity must be finite and >= 0 [1], got {self.continuity!r}")
        object.__setattr__(self, "continuity", rho)


@dataclass(frozen=True)
class ServoGains:
    """Gains of the independent leg-length servos.

    Attributes:
        position_gain: ``k_p`` [1/s] (leg-length loop bandwidth).
        integral_gain: ``k_i`` [1/s^2].
    """

    position_gain: float = _gain(40.0, "1/s")
    integral_gain: float = _gain(200.0, "1/s^2")

    def __post_init__(self) -> None:
        _check_gains(self)


@dataclass(frozen=True)
class ControlOutput:
    """One control sample: ``command`` (4,) valve commands [1]; ``forces`` (4,) the force set-points
    [N] (NaN for the servos); ``angles`` (3,) the estimate [rad]; ``fault`` the detected
    ``(leg, kind)`` or None; ``mpc_status`` the last MPC status (str)."""

    command: np.ndarray
    forces: np.ndarray
    angles: np.ndarray
    fault: tuple[int, str] | None
    mpc_status: str


_jit = numba.njit(cache=True, nogil=True, error_model="numpy")


@_jit
def spool_for_force_rate(row: np.ndarray, length: float, pA: float, pB: float, rate: float, target: float) -> float:
    """Spool position [1] in ``[-1, 1]`` at which the force rate of the leg is ``target`` [N/s] at the
    current pressures [Pa], length [m] and leg rate ``rate`` [m/s] (continuity with the orifice
    law inverted exactly, by bisection: ``fdot(x) = beta (A_p Q_A(x) / V_A - A_a Q_B(x) / V_B) -
    beta (A_p^2 / V_A + A_a^2 / V_B) ldot - beta Q_L (A_p / V_A + A_a / V_B)`` increases with ``x``)."""
    VA, VB = chamber_volumes(row, length)
    Ap, Aa, beta = row[P_AP], row[P_AA], row[P_BETA]
    cA, cB = beta * Ap / VA, beta * Aa / VB
    need = target + (cA * Ap + cB * Aa) * rate + (cA + cB) * row[P_CL] * (pA - pB)
    lo, hi = -1.0, 1.0
    qa, qb, _, _ = valve_flows(row, hi, pA, pB, 0)
    if cA * qa - cB * qb <= need:
        return hi
    qa, qb, _, _ = valve_flows(row, lo, pA, pB, 0)
    if cA * qa - cB * qb >= need:
        return lo
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        qa, qb, _, _ = valve_flows(row, mid, pA, pB, 0)
        if cA * qa - cB * qb < need:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


@_jit
def force_commands(
    params: np.ndarray,
    forces: np.ndarray,
    measured: np.ndarray,
    lengths: np.ndarray,
    pressures: np.ndarray,
    rates: np.ndarray,
    integral: np.ndarray,
    dt: float,
    bandwidth: float,
    integral_bandwidth: float,
    integral_max: float,
    out: np.ndarray,
) -> None:
    """Per-leg force loops: the force rate ``fdot_ref = w_f (e + w_i int e)``, ``e = f_d - f_m`` (set-points
    ``forces`` and measured forces ``measured`` (4,) [N]), turned into the spool that gives it at the
    measured pressures (4, 2) [Pa], lengths (4,) [m] and leg rates ``rates`` (4,) [m/s] (the
    load-flow feed-forward) by :func:`spool_for_force_rate`; ``integral`` (4,) [N s] updated in place
    (clipped to ``+-integral_max``, held while the spool saturates in the error's direction:
    anti-windup); ``out`` (4,) the commands [1] in ``[-1, 1]``."""
    for i in range(4):
        r = params[i]
        err = forces[i] - measured[i]
        trial = min(max(integral[i] + err * dt, -integral_max), integral_max)
        target = bandwidth * (err + integral_bandwidth * trial)
        x = spool_for_force_rate(r, lengths[i], pressures[i, 0], pressures[i, 1], rates[i], target)
        if abs(x) < 1.0 or err * x < 0:
            integral[i] = trial
        out[i] = x


@_jit
def implied_rates(
    params: np.ndarray,
    spool: np.ndarray,
    pressures: np.ndarray,
    previous: np.ndarray,
    lengths: np.ndarray,
    dt: float,
    out: np.ndarray,
    steps: np.ndarray,
) -> None:
    """Piston rate [m/s] each chamber's continuity implies, ``out`` (4, 2): chamber A
    ``(Q_A - V_A / beta dp_A/dt) / A_p``, chamber B ``-(Q_B - V_B / beta dp_B/dt) / A_a`` (valve-model
    flows at the spool model ``spool`` (4,) [1]; pressures and previous pressures (4, 2) [Pa]).
    ``steps`` (4, 2) [Pa]: the pressure step in each chamber that would explain the two rates'
    difference, ``beta dt A / V (rate_B - rate_A)`` (a biased sensor's step in one sample)."""
    for i in range(4):
        r = params[i]
        qa, qb, _, _ = valve_flows(r, spool[i], pressures[i, 0], pressures[i, 1], 0)
        VA, VB = chamber_volumes(r, lengths[i])
        beta = r[P_BETA]
        out[i, 0] = (qa - VA / beta * (pressures[i, 0] - previous[i, 0]) / dt) / r[P_AP]
        out[i, 1] = (-qb + VB / beta * (pressures[i, 1] - previous[i, 1]) / dt) / r[P_AA]
        diff = out[i, 1] - out[i, 0]
        steps[i, 0] = beta * dt * r[P_AP] / VA * diff
        steps[i, 1] = beta * dt * r[P_AA] / VB * diff


#: per-sample gain of the leakage-coefficient fit (a 100-sample memory at 1 kHz) [1]
LEAK_FIT_GAIN = 0.01
#: how long a bias-like step of a leg's reading counts as that leg's step: it turns a leak alarm
#: into a sensor bias, and a suspect whose residual rose later than its step history reaches
#: takes it [s]
LEAK_MEMORY = 0.1


@_jit
def bias_chamber(steps: np.ndarray, jumps: np.ndarray, bias_step: float) -> int:
    """The chamber (0 or 1) whose reading stepped as a biased sensor's does, or -1. ``steps`` (2,)
    [Pa]: the step in each chamber that would explain the two chambers' disagreement
    (:func:`implied_rates`); ``jumps`` (2,) [Pa]: the readings' changes over the sample. The chamber
    that jumped more, when its step exceeds ``bias_step`` [Pa], its jump is within 35 % of that
    step and the other chamber's jump below 35 % of it (a burst hose drops both, a lock steps neither)."""
    c = 0 if abs(jumps[0]) >= abs(jumps[1]) else 1
    size = abs(steps[c])
    if size > bias_step and abs(jumps[c] - steps[c]) < 0.35 * size and abs(jumps[1 - c]) < 0.35 * size:
        return c
    return -1


@_jit
def monitor_residuals(
    params: np.ndarray,
    spool: np.ndarray,
    pressures: np.ndarray,
    previous: np.ndarray,
    lengths: np.ndarray,
    rates: np.ndarray,
    forces: np.ndarray,
    measured: np.ndarray,
    dt: float,
    gain: float,
    low_pressure: float,
    force_residual: np.ndarray,
    leak_residual: np.ndarray,
    leak_fit: np.ndarray,
    fit_coefficient: float,
    fit_flow: float,
    implied: np.ndarray,
    steps: np.ndarray,
    jumps: np.ndarray,
    t: float,
    bias_step: float,
    bias_seen: np.ndarray,
) -> tuple[int, float, int, float, int]:
    """One sample of the monitor's residuals, in place: ``force_residual`` (4,) [N] low-passed
    ``forces - measured`` (gain ``gain`` per sample); the implied rates and steps of
    :func:`implied_rates` into ``implied``, ``steps`` (4, 2); ``jumps`` (4, 2) [Pa] the pressure
    changes since ``previous`` (which then takes the pressures); ``leak_residual`` (4,) [m^3/s]
    low-passed continuity residual ``(A_p (v_A - ldot) + A_a (v_B - ldot)) / 2`` (``v`` the implied
    rates, ``ldot`` the estimated ``rates`` [m/s]); ``leak_fit`` (4, 2) the low-passed (gain
    :data:`LEAK_FIT_GAIN`) products ``leak * dp`` and ``dp^2`` of the unfiltered continuity residual
    with the chambers' pressure difference ``dp = p_A - p_B``: their ratio is the least-squares
    leakage coefficient beyond the model's [m^3/(s Pa)] (a leak passes ``C_L dp``, small where
    ``dp`` is), their ratio times the RMS ``dp`` the leaking flow the fit explains [m^3/s].
    Returns ``(worst, short, leak, value, fit_leg)``: the leg with both chambers below
    ``low_pressure`` [Pa] falling furthest short of its set-point and by how much [N] (-inf when
    no leg is that low; leg 0), the leg with the largest ``|leak_residual|`` and its value, and of
    the legs whose fitted coefficient exceeds ``fit_coefficient`` [m^3/(s Pa)] and whose explained
    flow exceeds ``fit_flow`` [m^3/s] the one with the largest flow (-1: none). ``bias_seen`` (4, 5)
    takes ``(t, steps, jumps)`` (this sample's two steps and two jumps) of a leg whose one
    chamber's reading stepped in this sample as a biased sensor's does (:func:`bias_chamber`)."""
    implied_rates(params, spool, pressures, previous, lengths, dt, implied, steps)
    worst, short = 0, -math.inf
    for i in range(4):
        r = params[i]
        force_residual[i] += gain * ((forces[i] - measured[i]) - force_residual[i])
        leak = 0.5 * (r[P_AP] * (implied[i, 0] - rates[i]) + r[P_AA] * (implied[i, 1] - rates[i]))
        leak_residual[i] += 0.02 * (leak - leak_residual[i])
        dp = pressures[i, 0] - pressures[i, 1]
        leak_fit[i, 0] += LEAK_FIT_GAIN * (leak * dp - leak_fit[i, 0])
        leak_fit[i, 1] += LEAK_FIT_GAIN * (dp * dp - leak_fit[i, 1])
        if max(pressures[i, 0], pressures[i, 1]) < low_pressure and force_residual[i] > short:
            worst, short = i, force_residual[i]
        for c in range(2):
            jumps[i, c] = pressures[i, c] - previous[i, c]
            previous[i, c] = pressures[i, c]
        if bias_chamber(steps[i], jumps[i], bias_step) >= 0:
            bias_seen[i, 0] = t
            bias_seen[i, 1], bias_seen[i, 2] = steps[i, 0], steps[i, 1]
            bias_seen[i, 3], bias_seen[i, 4] = jumps[i, 0], jumps[i, 1]
    leak_leg = 0
    for i in range(1, 4):
        if abs(leak_residual[i]) > abs(leak_residual[leak_leg]):
            leak_leg = i
    fit_leg, most = -1, fit_flow
    for i in range(4):
        if leak_fit[i, 1] > 0.0:
            flow = leak_fit[i, 0] / math.sqrt(leak_fit[i, 1])
            if leak_fit[i, 0] > fit_coefficient * leak_fit[i, 1] and flow > most:
                fit_leg, most = i, flow
    return worst, short, leak_leg, leak_residual[leak_leg], fit_leg


@_jit
def observer_step(
    R: np.ndarray,
    omega: np.ndarray,
    disturbance: np.ndarray,
    lengths: np.ndarray,
    alpha: np.ndarray,
    m: np.ndarray,
    a: np.ndarray,
    dt: float,
    l1: float,
    l2: float,
    l3: float,
    J: np.ndarray,
    estimated_lengths: np.ndarray,
    null: np.ndarray,
) -> None:
    """One sample of the pose observer (class docstring of the cascade), in place: ``R`` (3, 3),
    ``omega`` (3,) [rad/s], ``disturbance`` (3,) [rad/s^2]; ``lengths`` (4,) [m] measured, ``alpha``
    (3,) [rad/s^2] the prediction input; fills ``J`` (4, 3), ``estimated_lengths`` (4,) and the unit
    null vector ``null`` (4,) at the new estimate."""
    Rp = np.empty((3, 3))
    so3.exp_left_into(omega[0] * dt, omega[1] * dt, omega[2] * dt, R, Rp)
    Rm = Rp.copy()
    T = np.empty((3, 3))
    for _ in range(2):  # Gauss-Newton on the lengths (J has full column rank in the workspace)
        legs.jacobian_into(Rm, m, a, estimated_lengths, J)
        A = J.T @ J
        b = J.T @ (lengths - estimated_lengths)
        d = np.linalg.solve(A, b)
        so3.exp_left_into(d[0], d[1], d[2], Rm, T)
        Rm[:, :] = T
    e0, e1, e2 = so3.log_of(Rm @ Rp.T)
    so3.exp_left_into(l1 * e0, l1 * e1, l1 * e2, Rp, R)
    for k, e in enumerate((e0, e1, e2)):
        omega[k] += (alpha[k] + disturbance[k]) * dt + l2 * e
        disturbance[k] += l3 * e
    legs.jacobian_into(R, m, a, estimated_lengths, J)
    legs.minors_null_into(J, np.empty(4), null)


@_jit
def lock_velocity(
    R: np.ndarray, inertia_body: np.ndarray, J: np.ndarray, leg: int, rate: float, omega: np.ndarray
) -> None:
    """``omega`` (3,) [rad/s] projected in place onto ``J_leg omega = rate`` [m/s] in the metric of
    the world inertia ``R I_B R^T`` (with ``rate`` 0 the impulse of a lock on leg ``leg``: a plastic
    impact)."""
    Iw = R @ inertia_body @ R.T
    Ji = J[leg].copy()
    v = np.linalg.solve(Iw, Ji)
    omega -= v * (Ji @ omega - rate) / (Ji @ v)


@_jit
def euler_prediction(
    R: np.ndarray,
    inertia_body: np.ndarray,
    first_moment: np.ndarray,
    gravity: np.ndarray,
    omega: np.ndarray,
    J: np.ndarray,
    forces: np.ndarray,
    locked: int,
    momentum_bandwidth: float,
    dt: float,
    momentum: np.ndarray,
    residual: np.ndarray,
    alpha: np.ndarray,
) -> None:
    """Euler's equation with the leg forces ``forces`` (4,) [N] about C: ``alpha`` (3,) [rad/s^2]
    ``= I_w^-1 (J^T f + (R c) x g - omega x I_w omega)``, with a lock on leg ``locked`` (>= 0; -1:
    none) the constrained one (its reaction keeps ``J_i alpha = 0``); and one step of the
    generalised-momentum observer ``dh/dt = J^T f + tau_g + r``, ``r = k_o (I_w omega - h)``
    (``momentum`` h and ``residual`` r (3,) [N m s, N m] updated in place)."""
    Iw = R @ inertia_body @ R.T
    tau = J.T @ forces + np.cross(R @ first_moment, gravity)
    h = Iw @ omega
    alpha[:] = np.linalg.solve(Iw, tau - np.cross(omega, h))
    if locked >= 0:
        Ji = J[locked].copy()
        v = np.linalg.solve(Iw, Ji)
        alpha -= v * (Ji @ alpha) / (Ji @ v)
    momentum += dt * (tau + residual)
    residual[:] = momentum_bandwidth * (h - momentum)


@_jit
def attitude_command(
    R_d: np.ndarray,
    R: np.ndarray,
    omega_d: np.ndarray,
    omega: np.ndarray,
    alpha_d: np.ndarray,
    k_R: float,
    k_w: float,
    J: np.ndarray,
    locked: int,
    dt: float,
    alpha: np.ndarray,
) -> None:
    """``alpha`` (3,) [rad/s^2] ``= alpha_d + k_R log(R_d R^T) + k_w (omega_d - omega)``, with a lock on
    leg ``locked`` (>= 0) projected onto ``J_i alpha = 0``; then ``R_d <- exp(omega_d dt) R_d`` in place."""
    e0, e1, e2 = so3.log_of(R_d @ R.T)
    alpha[0] = alpha_d[0] + k_R * e0 + k_w * (omega_d[0] - omega[0])
    alpha[1] = alpha_d[1] + k_R * e1 + k_w * (omega_d[1] - omega[1])
    alpha[2] = alpha_d[2] + k_R * e2 + k_w * (omega_d[2] - omega[2])
    if locked >= 0:
        Ji = J[locked]
        alpha -= Ji * (Ji @ alpha) / (Ji @ Ji)
    T = R_d.copy()
    so3.exp_left_into(omega_d[0] * dt, omega_d[1] * dt, omega_d[2] * dt, T, R_d)


@dataclass
class _Suspect:
    """A leg isolated by the torque residual (its Jacobian row fits it) whose fault is not decided yet.

    Attributes:
        leg: the leg (0..3). onset: time of the onset [s].
        steps: (2,) the largest step of the two chambers' disagreement around the onset [Pa]
            (:func:`implied_rates`: a biased sensor's reading steps once).
        jumps: (2,) the pressure changes of that sample [Pa] (the chamber whose reading jumped).
        rows: (4,) bool, the legs whose Jacobian rows fit the residual at the onset (near-parallel
            rows: a lock of either stops both).
        planned: (4,) leg motions the plan asked for since the onset [m].
        moved: (4, 2) leg motions each chamber's continuity implies since the sample after the onset [m].
        held: the controller treats ``leg`` as locked until the evidence tells (no step seen).
        biased: one chamber's reading stepped (a sensor bias, decided ``stuck_window`` after the onset).
    """

    leg: int
    onset: float
    steps: np.ndarray
    jumps: np.ndarray
    rows: np.ndarray
    planned: np.ndarray = field(default_factory=lambda: np.zeros(4))
    moved: np.ndarray = field(default_factory=lambda: np.zeros((4, 2)))
    held: bool = False
    biased: bool = False


class _Legs:
    """Shared per-leg hydraulics knowledge of the controllers (nominal model)."""

    def __init__(self, leg: HydraulicLeg) -> None:
        self.leg = leg
        self.row = leg.row()
        self.Ap, self.Aa = self.row[P_AP], self.row[P_AA]
        self.ps, self.pt, self.K = self.row[P_PS], self.row[P_PT], self.row[P_KV]
        w = 2 * math.pi * leg.valve_bandwidth
        #: effective delay of the spool [s]: 2 zeta / w (second order) or 1 / w (first order)
        self.lag = 2 * leg.valve_damping / w if leg.valve_order == 2 else 1.0 / w

    def spool_for_flow(self, q: float, pA: float, pB: float) -> float:
        """Spool position passing the flow ``q`` [m^3/s] into chamber A (q > 0) or out of it
        (q < 0: into B ``q A_a / A_p``), inverting the orifice law at the measured drops."""
        if q >= 0:
            return q / (self.K * math.sqrt(max(self.ps - pA, _MIN_DP)))
        return q * (self.Aa / self.Ap) / (self.K * math.sqrt(max(self.ps - pB, _MIN_DP)))


class _Observer:
    """Pose (R, omega) and an unexplained angular acceleration ``d`` from the measured lengths:
    Gauss-Newton + a third-order (extended-state) SO(3) observer."""

    def __init__(
        self, robot: HydraulicShoulder, angles: np.ndarray, dt: float, bandwidth: float, disturbance: float
    ) -> None:
        self.m = np.ascontiguousarray(robot.moving_points, dtype=np.float64)
        self.a = np.ascontiguousarray(robot.base_points, dtype=np.float64)
        self.R = np.ascontiguousarray(so3.rotation_from_angles(angles), dtype=np.float64)
        self.omega = np.zeros(3)
        self.disturbance = np.zeros(3)
        self.dt = dt
        # characteristic polynomial (s^2 + 2 zeta w s + w^2)(s + w_d), zeta = 0.8
        w, wd, z = bandwidth, disturbance, 0.8
        self.l1, self.l2, self.l3 = (2 * z * w + wd) * dt, (w**2 + 2 * z * w * wd) * dt, w**2 * wd * dt
        self.J = np.empty((4, 3))
        self.lengths = np.empty(4)
        self.null = np.empty(4)  # unit null vector of J (J^T n = 0)

    def update(self, lengths: np.ndarray, alpha: np.ndarray) -> None:
        observer_step(
            self.R, self.omega, self.disturbance, lengths, alpha, self.m, self.a, self.dt,
            self.l1, self.l2, self.l3, self.J, self.lengths, self.null,
        )  # fmt: skip

    @property
    def angles(self) -> np.ndarray:
        return so3.vectors_batch(self.R[None])[0]


class AllocationCascade:
    """MPC -> computed torque + SO(3) PD -> ForceAllocator -> per-leg force control (module docstring).

    Args:
        robot, dynamics: the model the controller believes (mass properties incl. payload, gravity).
        mpc: :class:`~shoulder_opt.mpc.TrackingMPC` (its ``dt`` is the MPC period).
        trajectory: the reference. dt: control period [s] (default 1e-3).
        leg: the nominal :class:`~shoulder_opt.hydraulics.HydraulicLeg`. gains: :class:`CascadeGains`.
        angles: initial estimate (3,) [rad]. detect_faults: run the fault monitor (default True).
    """

    def __init__(
        self,
        robot: HydraulicShoulder,
        dynamics: PlatformDynamics,
        mpc: TrackingMPC,
        trajectory: Trajectory,
        dt: float = 1e-3,
        leg: HydraulicLeg | None = None,
        gains: CascadeGains | None = None,
        angles: np.ndarray | None = None,
        detect_faults: bool = True,
    ) -> None:
        self.robot, self.dynamics, self.mpc, self.trajectory = robot, dynamics, mpc, trajectory
        # the mass properties (derived properties of PlatformDynamics, computed once here)
        self._inertia_body = np.array(dynamics.inertia_body)
        self._first_moment = np.array(dynamics.first_moment)
        self._gravity = np.array(dynamics.gravity)
        self._mass = (self._inertia_body, self._first_moment, self._gravity)
        self.dt = _positive(dt, "dt", "s")
        ratio = mpc.dt / self.dt
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ControlError(f"the MPC period {mpc.dt} s must be a multiple of the control period {self.dt} s")
        self.mpc_every = int(round(ratio))
        self.legs = _Legs(HydraulicLeg() if leg is None else leg)
        self.gains = CascadeGains() if gains is None else gains
        g = self.gains
        q0 = trajectory.angles(0.0) if angles is None else np.asarray(angles, dtype=float)
        self.observer = _Observer(robot, q0, self.dt, g.observer_bandwidth, g.disturbance_bandwidth)
        cyl = self.legs.leg.cylinder
        self._specs: dict[int | None, AllocationSpec] = {
            None: AllocationSpec(objective="preload", preload=g.preload, actuators=cyl, continuity=g.continuity),
            **{
                i: AllocationSpec(
                    objective="preload", preload=g.preload, actuators=cyl, failed=[i], continuity=g.continuity
                )
                for i in range(4)
            },
        }
        self.allocators = {k: ForceAllocator(robot, s) for k, s in self._specs.items()}
        self.k_R = g.attitude_bandwidth**2
        self.k_w = 2 * g.attitude_damping * g.attitude_bandwidth
        self.k = 0
        self._mpc_phase = 0  # the MPC runs at the samples k with (k - phase) % mpc_every == 0
        self.alpha_cmd = np.zeros(3)
        self.alpha_ff = np.zeros(3)  # the observer's prediction input [rad/s^2]
        self.plan = np.zeros((2, 3))
        self.R_d = self.observer.R.copy()
        self.mpc_status = "none"
        self.forces_prev: np.ndarray | None = None
        self.detect = bool(detect_faults)
        # fault monitor state
        self.fault: tuple[int, str] | None = None
        self.fault_time: float | None = None
        self.momentum_estimate: np.ndarray | None = None
        self.residual = np.zeros(3)
        self.force_residual = np.zeros(4)
        self.leak_residual = np.zeros(4)
        #: low-passed (residual * dp, dp^2) per leg: the leakage-coefficient fit (monitor_residuals)
        self.leak_fit = np.zeros((4, 2))
        #: per leg (t, steps (2), jumps (2)) of the last sample whose one chamber's reading stepped
        #: like a bias's (monitor_residuals)
        self._bias_seen = np.array([[-math.inf, 0.0, 0.0, 0.0, 0.0]] * 4)
        #: estimated pressure-sensor biases (4, 2) [Pa], subtracted from the readings
        self.pressure_bias = np.zeros((4, 2))
        self._steps, self._jumps = np.zeros((4, 2)), np.zeros((4, 2))
        # the chambers' steps and jumps of the last samples (the residual's rise time, 1 / k_o): a
        # small bias's torque residual crosses its threshold some samples after the step
        n_hist = max(2, int(round(1.0 / (self.gains.momentum_bandwidth * self.dt))))
        self._step_history = np.zeros((n_hist, 2, 4, 2))  # [sample, steps / jumps, leg, chamber]
        self._count = np.zeros(3, dtype=int)
        #: the leg the torque residual isolated while its fault is not decided yet (or None)
        self.suspect: _Suspect | None = None
        self._cleared = -1  # a suspect cleared by its motion, not suspected again while the residual lasts
        self._implied_rate = np.zeros((4, 2))  # piston rates the two chambers' continuity implies [m/s]
        self._plan_rate = np.zeros(4)  # planned leg rates of the last sample [m/s]
        self._prev_p: np.ndarray | None = None
        self._spool = np.zeros(4)  # mean spool position of the model over the last sample [1]
        self._spool_state = np.zeros((4, 2))  # the model's spool position and rate [1, 1/s]
        self._f_meas = np.zeros(4)
        self._f_int = np.zeros(4)
        self._int_max = 3000.0 / self.gains.force_integral  # the integral term adds at most 3 kN of error
        self.last_tau = np.zeros(3)
        self._f_max = float(cyl.max_push_force)
        self._params = self.legs.leg.parameter_table()
        self._warm_up()

    def _warm_up(self) -> None:
        """Compile / load every kernel of :meth:`update` now (not inside a control step), on copies."""
        ob = self.observer
        R, w, z3, J = ob.R.copy(), np.zeros(3), np.zeros(3), ob.J.copy()
        f, p = np.full(4, self.gains.preload), np.tile(self.legs.leg.null_pressures(), (4, 1))
        lengths = self.robot.inverse_kinematics(ob.angles)
        observer_step(R, w, np.zeros(3), lengths, z3, ob.m, ob.a, self.dt, 0.0, 0.0, 0.0, J, np.empty(4), np.empty(4))
        lock_velocity(R, self._inertia_body, J, 0, 0.0, w)
        for locked in (-1, 0):
            euler_prediction(
                R, self._inertia_body, self._first_moment, self._gravity, w, J, f, locked, 1.0, self.dt,
                np.zeros(3), np.zeros(3), np.zeros(3),
            )  # fmt: skip
            attitude_command(R.copy(), R, z3, z3, z3, 1.0, 1.0, J, locked, self.dt, np.zeros(3))
        leg_forces(self._params, p, np.zeros(4), np.empty(4))
        bias_chamber(np.zeros(2), np.zeros(2), 1.0)
        spool_means(self._params, np.zeros(4), np.zeros((4, 2)), self.dt, _SPOOL_SUBSTEPS, np.empty(4))
        e4, e42 = np.zeros(4), np.zeros((4, 2))
        monitor_residuals(
            self._params, e4, p, p.copy(), lengths, e4, f, f, self.dt, 0.1, 1e6, e4.copy(), e4.copy(), e42.copy(),
            1.0, 1.0, e42.copy(), e42.copy(), e42.copy(), 0.0, 1.0, np.zeros((4, 5)),
        )  # fmt: skip
        force_commands(self._params, f, f, lengths, p, np.zeros(4), np.zeros(4), self.dt, 1.0, 1.0, 1.0, np.empty(4))
        torque_into(
            ob.angles[None], w[None], z3[None], self._inertia_body, self._first_moment, self._gravity, np.empty((1, 3))
        )

    # ------------------------------------------------------------------ helpers
    def _measured_forces(self, p: np.ndarray, rates: np.ndarray) -> np.ndarray:
        f = np.empty(4)
        leg_forces(self._params, p, rates, f)
        return f

    def _lock_preload(self, f3: np.ndarray, leg: int) -> np.ndarray:
        """Working-leg forces (4,) [N] with a locked leg ``leg``: the lock takes any force along its
        leg, so ``f3 + s n`` (``f3`` the three-leg allocation, ``J^T f3 = tau``, ``n`` the null vector
        of ``J``: ``J^T n = 0``) gives the same motion for every ``s``. ``s`` minimises
        ``sum_j f_j^2`` over the working legs subject to ``preload <= f_j <= f_max`` (the largest
        lower bound when the box is empty)."""
        n = self.observer.null
        lo, hi = -math.inf, math.inf
        for j in range(4):
            if j == leg or abs(n[j]) < 1e-12:
                continue
            a, b = (self.gains.preload - f3[j]) / n[j], (self._f_max - f3[j]) / n[j]
            if n[j] < 0:
                a, b = b, a
            lo, hi = max(lo, a), min(hi, b)
        nw = n.copy()
        nw[leg] = 0.0
        s = -float(f3 @ nw) / float(nw @ nw)
        s = lo if lo > hi else min(max(s, lo), hi)
        return f3 + s * nw

    def _monitor(self, t: float, p: np.ndarray, rates: np.ndarray, lengths: np.ndarray) -> None:
        """Update the residuals; on a confirmed fault set :attr:`fault` and reconfigure."""
        self._diagnose(t, p, rates, lengths)
        self._step_history[self.k % len(self._step_history), 0] = self._steps
        self._step_history[self.k % len(self._step_history), 1] = self._jumps

    def _diagnose(self, t: float, p: np.ndarray, rates: np.ndarray, lengths: np.ndarray) -> None:
        g, dt, ob = self.gains, self.dt, self.observer
        if self._prev_p is None or self.forces_prev is None:  # the first sample: nothing to compare yet
            self._prev_p = p.copy()
            return
        # force residual (a limp leg), the piston rate each chamber's continuity implies (valve flow
        # minus the compressibility term, over the area: a direct measurement of a leg's motion) and
        # the continuity residual (a leak)
        worst, short, leak, leak_value, fit_leg = monitor_residuals(
            self._params, self._spool, p, self._prev_p, lengths, rates, self.forces_prev, self._f_meas, dt,
            min(1.0, dt * g.momentum_bandwidth), 0.15 * self.legs.ps, self.force_residual, self.leak_residual,
            self.leak_fit, g.leak_coefficient, g.leak_fit_flow, self._implied_rate, self._steps, self._jumps, t,
            g.bias_step, self._bias_seen,
        )  # fmt: skip
        if self.fault is not None or t < 0.2:  # one fault at a time; let the start transient settle
            return
        n_conf = max(1, int(round(g.confirm_time / dt)))
        r = self.residual
        rn = math.sqrt(float(r @ r))
        J = ob.J
        candidate: tuple[int, str] | None = None
        # torque residual along one leg's row: a locked leg or a biased sensor. Which one is
        # decided from the evidence (`_Suspect`): a biased sensor steps one chamber's reading, a
        # lock steps neither and stops the leg although the plan moves it
        if rn > g.torque_threshold:
            fits = [np.linalg.norm(r - J[i] * (J[i] @ r) / (J[i] @ J[i])) / rn for i in range(4)]
            i = int(np.argmin(fits))
            if self.suspect is None and fits[i] < 0.35 and i != self._cleared:
                # the largest step of the two chambers' disagreement around the onset: (steps, jumps)
                h = self._step_history
                h[self.k % len(h), 0], h[self.k % len(h), 1] = self._steps, self._jumps  # this sample's
                m = int(np.argmax(np.abs(h[:, 0, i, 0])))
                rows = np.array([f < 0.35 for f in fits])  # near-parallel rows fit as well
                steps, jumps = h[m, 0, i].copy(), h[m, 1, i].copy()
                seen = self._bias_seen[i]
                if t - seen[0] <= LEAK_MEMORY and abs(seen[1]) > abs(steps[0]):
                    # a small bias's residual can cross the threshold later than the history reaches
                    steps, jumps = seen[1:3].copy(), seen[3:5].copy()
                self.suspect = _Suspect(i, t, steps, jumps, rows)
        else:
            self._cleared = -1  # the residual that cleared a leg has gone
            if self.suspect is not None and not (self.suspect.held or self.suspect.biased):
                self.suspect = None  # a step that is no bias (a burst hose drops both chambers) and no lock
        sus = self.suspect
        if sus is not None:
            i = sus.leg
            waited = t - sus.onset
            sus.planned += self._plan_rate * dt
            if t > sus.onset:  # from the sample after the onset (a bias is a step of one chamber's reading)
                sus.moved += self._implied_rate * dt
                if waited <= g.stuck_window + 0.5 * dt and abs(self._steps[i, 0]) > abs(sus.steps[0]):
                    sus.steps, sus.jumps = self._steps[i].copy(), self._jumps[i].copy()
            planned = np.abs(sus.planned)
            # the motion both chambers imply at most / at least (a lock stops both; a chamber
            # disagreeing with the other, e.g. a burst hose's, leaves it undecided)
            most, least = np.abs(sus.moved).max(axis=1), np.abs(sus.moved).min(axis=1)
            # legs whose row fits the residual and that the plan moved while they did not: a lock
            # of one of them (with near-parallel rows a lock of either stops both: undecided)
            stopped = np.flatnonzero(sus.rows & (planned > g.stuck_motion) & (most < 0.35 * planned))
            # one chamber's reading stepped as a biased sensor's does (a lock steps neither)
            stepped = bias_chamber(sus.steps, sus.jumps, g.bias_step) >= 0
            # held as a lock until the evidence tells (`update`) unless the chambers disagreed by a
            # step: a lock steps neither
            c = int(np.argmax(np.abs(sus.jumps)))
            sus.held, sus.biased = abs(float(sus.steps[c])) <= g.bias_step, stepped
            if waited >= g.stuck_window - 0.5 * dt:
                if stepped:
                    candidate = (i, "sensor_bias")
                elif sus.held and len(stopped) == 1:
                    candidate = (int(stopped[0]), "stuck")  # the plan moved the leg, it did not move
                elif sus.held and len(stopped) > 1:
                    # near-parallel rows: a lock of either stops both, but only the locked one exactly;
                    # the other keeps the part of its motion off the locked row. The stillest leg is
                    # the lock once every other one moved clearly more (3x its share of the plan and
                    # by more than the implied rates' drift, a tenth of ``stuck_motion``)
                    share = most[stopped] / planned[stopped]
                    order = np.argsort(share)
                    a, others = int(stopped[order[0]]), stopped[order[1:]]
                    if np.all(most[others] / planned[others] > 3.0 * share[order[0]]) and np.all(
                        most[others] - most[a] > 0.1 * g.stuck_motion
                    ):
                        candidate = (a, "stuck")
                elif least[i] > max(g.stuck_motion, 0.6 * planned[i]):
                    # the leg moves (no lock) and no chamber stepped (no bias): not a fault of this leg
                    self.suspect, self._cleared = None, i
                # otherwise the evidence cannot tell yet: the suspect stays (the controller holds
                # the leg's direction, see `update`) until the plan moves the leg or the leg moves
        # limp: a leg falls short of its set-point with both chambers near tank (burst / open to tank)
        limp = short > g.force_threshold
        self._count[1] = self._count[1] + 1 if limp else 0
        # a leak: the unexplained flow, or (where the chambers' pressure difference is small and so
        # is the leaking flow) the leakage coefficient fitted to it
        flowing = abs(leak_value) > g.leak_threshold
        leaking = flowing or fit_leg >= 0
        self._count[2] = self._count[2] + 1 if leaking else 0
        # a lock stops the piston at once: in the sample after it both chambers' continuity imply
        # (almost) no motion while the plan moved the leg (a biased sensor steps one chamber's reading)
        moving = np.abs(self._plan_rate)
        still = np.flatnonzero((np.abs(self._implied_rate).max(axis=1) < 0.5 * moving) & (moving > g.lock_rate))
        stepped = self.suspect is not None and not self.suspect.held  # its chambers disagreed by a step
        if len(still) == 1 and not (stepped and self.suspect is not None and self.suspect.leg == still[0]):
            i = int(still[0])
            # not against the torque residual: once there is one, it must lie along this leg's row
            if rn <= g.torque_threshold or np.linalg.norm(r - J[i] * (J[i] @ r) / (J[i] @ J[i])) < 0.35 * rn:
                candidate = (i, "stuck")
        found: tuple[int, str] | None = None
        if self._count[1] >= n_conf:
            found = (worst, "limp")
        elif candidate is not None:
            found = candidate
        elif self.suspect is None and self._count[2] >= n_conf and rn < 0.5 * g.torque_threshold:
            i = leak if flowing else fit_leg  # a leak explains no torque residual
            # a biased reading corrupts the continuity residual as a leak does, and a small bias
            # leaves the torque residual below its threshold: a bias-like step of that leg within
            # the leak residuals' memory makes it a sensor bias
            found = (i, "sensor_bias" if t - self._bias_seen[i, 0] <= LEAK_MEMORY else "leaking")
        if found is None:
            return
        self.fault, self.fault_time = found, t
        i, kind = found
        self.suspect = None
        if kind == "sensor_bias":
            # the biased chamber is the one whose reading jumped; its bias the step that explains
            # the two chambers' disagreement at that sample (the suspect's, or the last bias-like one)
            steps, jumps = (
                (sus.steps, sus.jumps) if sus is not None else (self._bias_seen[i, 1:3], self._bias_seen[i, 3:5])
            )
            c = int(np.argmax(np.abs(jumps)))
            step = float(steps[c])
            self.pressure_bias[i, c] += step
            self._prev_p[i, c] -= step
            self._f_int[:] = 0.0  # the force loops integrated the wrong reading
        elif kind in ("stuck", "limp"):
            self.mpc.set_leg_failure(i, kind)
            self.R_d = ob.R.copy()  # re-plan from where the platform is, in this sample
            self._mpc_phase = self.k
        # a leak is flagged only: the leg still builds its force (its force loop makes up the
        # leaking flow), dropping it would leave three legs without preload freedom

    # ------------------------------------------------------------------ step
    def update(self, t: float, lengths: np.ndarray, pressures: np.ndarray) -> ControlOutput:
        """One control sample at time ``t`` [s] from the measured lengths (4,) [m] and pressures (4, 2) [Pa]."""
        ob, g, dt = self.observer, self.gains, self.dt
        pressures = pressures - self.pressure_bias
        ob.update(lengths, self.alpha_ff)
        locked = self.fault[0] if self.fault is not None and self.fault[1] == "stuck" else -1
        if locked >= 0:  # the lock keeps J_i omega = 0 (also how the platform moved at the lock)
            lock_velocity(ob.R, self._inertia_body, ob.J, locked, 0.0, ob.omega)
        elif self.suspect is not None and self.suspect.held:
            # a leg the torque residual isolated, a lock not told from a sensor bias yet: its rate
            # is the one its chambers' continuity measures (a lock's 0, a free leg's own), and
            # neither the estimate's prediction nor the command accelerate it
            locked = self.suspect.leg
            rate_a, rate_b = self._implied_rate[locked]
            if abs(rate_a - rate_b) < g.lock_rate / 3:  # when the chambers agree (not a burst hose's)
                lock_velocity(ob.R, self._inertia_body, ob.J, locked, 0.5 * (rate_a + rate_b), ob.omega)
        angles = ob.angles
        rates = ob.J @ ob.omega
        self._f_meas = self._measured_forces(pressures, rates)
        # the acceleration the measured forces give (the observer's next prediction) and the
        # torque they do not explain (the monitor's momentum residual)
        if self.momentum_estimate is None:
            self.momentum_estimate = ob.R @ self._inertia_body @ ob.R.T @ ob.omega
        euler_prediction(
            ob.R, self._inertia_body, self._first_moment, self._gravity, ob.omega, ob.J, self._f_meas, locked,
            g.momentum_bandwidth, dt, self.momentum_estimate, self.residual, self.alpha_ff,
        )  # fmt: skip
        if self.detect:
            self._monitor(t, pressures, rates, lengths)
            if locked < 0 and self.fault is not None and self.fault[1] == "stuck":
                locked = self.fault[0]  # found in this sample: its command already knows the lock
                lock_velocity(ob.R, self._inertia_body, ob.J, locked, 0.0, ob.omega)
            elif locked < 0 and self.suspect is not None and self.suspect.held:
                locked = self.suspect.leg  # from this sample's command on (see above)
        # MPC at its own rate, planning from the desired pose (the inner loops close the loop on
        # the measurement; R_d restarts from the estimate when the two drift apart, e.g. a fault)
        if (self.k - self._mpc_phase) % self.mpc_every == 0:
            drift = float(np.linalg.norm(so3.vectors_batch((self.R_d @ ob.R.T)[None], so3.ROTATION_VECTOR)[0]))
            if drift > g.replan_distance:
                self.R_d = ob.R.copy()
                self.mpc.reset()
            ref = self.trajectory.horizon(t, self.mpc.dt, self.mpc.horizon)
            s = self.mpc.step(so3.vectors_batch(self.R_d[None])[0], ref)
            self.mpc_status = str(s.status)
            plan = np.asarray(s.predicted_omega, dtype=float)
            self.plan = plan[:2] if len(plan) >= 2 else np.vstack((plan[:1], plan[:1]))
        # omega_d: linear through the plan, centred so that its mean over the MPC sample is omega_0
        # (the MPC's discrete model R_{k+1} = exp(omega_k dt_mpc) R_k)
        s_frac = ((self.k - self._mpc_phase) % self.mpc_every + 0.5) / self.mpc_every - 0.5
        w_d = self.plan[0] + (self.plan[1] - self.plan[0]) * s_frac
        self._plan_rate = ob.J @ w_d
        a_d = (self.plan[1] - self.plan[0]) / self.mpc.dt
        attitude_command(
            self.R_d, ob.R, w_d, ob.omega, a_d, self.k_R, self.k_w, ob.J, locked, dt, self.alpha_cmd
        )  # also advances R_d to the next sample
        # computed torque (PlatformDynamics' kernel on the arrays of this sample)
        tau2 = np.empty((1, 3))
        finite = torque_into(angles[None], ob.omega[None], self.alpha_cmd[None], *self._mass, tau2)
        tau = tau2[0]
        self.last_tau = tau
        failed = self.fault[0] if self.fault is not None and self.fault[1] in ("stuck", "limp") else None
        if finite and math.isfinite(float(tau.sum())):  # a sum is finite only if every entry is
            f_d = np.array(self.allocators[failed].solve(angles, tau, previous=self.forces_prev).forces, dtype=float)
        else:  # the loop has diverged (a fault it does not handle): hold the last set-points
            f_d = np.full(4, np.nan)
            self.mpc_status = "non_finite"

        if not math.isfinite(float(f_d.sum())):
            f_d = self.forces_prev if self.forces_prev is not None else np.full(4, g.preload)
        elif self.fault is not None and self.fault[1] == "stuck":
            f_d = self._lock_preload(f_d, self.fault[0])
        if failed is not None:
            f_d[failed] = 0.0
        self.forces_prev = f_d
        # per-leg force control with flow feed-forward
        L = self.legs
        # the leg rate the flow must match, predicted over the valve's lag (spool + half a sample)
        lead = L.lag + 0.5 * dt
        w_ff = (ob.omega if g.feedforward == "measured" else w_d) + self.alpha_cmd * lead
        ld_d = ob.J @ w_ff
        u = np.empty(4)
        force_commands(
            self._params, f_d, self._f_meas, lengths, pressures, ld_d, self._f_int, dt,
            g.force_bandwidth, g.force_integral, self._int_max, u,
        )  # fmt: skip
        if self.fault is not None and self.fault[1] == "stuck":
            u[self.fault[0]] = 0.0  # a locked leg's force goes into the lock: close its valve
        # the valve model over the sample (the spool's mean: what the monitor's continuity sees)
        spool_means(self._params, u, self._spool_state, dt, _SPOOL_SUBSTEPS, self._spool)
        self.k += 1
        return ControlOutput(u, f_d, angles, self.fault, self.mpc_status)


class IndependentServos:
    """Four independent leg-length PI servos with velocity feed-forward (the baseline).

    Args:
        robot: kinematics (for the inverse kinematics of the reference).
        trajectory: the reference. dt: control period [s].
        leg: nominal :class:`~shoulder_opt.hydraulics.HydraulicLeg`. gains: :class:`ServoGains`.
    """

    def __init__(
        self,
        robot: HydraulicShoulder,
        trajectory: Trajectory,
        dt: float = 1e-3,
        leg: HydraulicLeg | None = None,
        gains: ServoGains | None = None,
    ) -> None:
        self.robot, self.trajectory = robot, trajectory
        self.dt = _positive(dt, "dt", "s")
        self.legs = _Legs(HydraulicLeg() if leg is None else leg)
        self.gains = ServoGains() if gains is None else gains
        self.integral = np.zeros(4)
        self.m = np.ascontiguousarray(robot.moving_points, dtype=np.float64)
        self.a = np.ascontiguousarray(robot.base_points, dtype=np.float64)
        self.fault = None

    def update(self, t: float, lengths: np.ndarray, pressures: np.ndarray) -> ControlOutput:
        """One control sample (see :meth:`AllocationCascade.update`)."""
        sample = self.trajectory.evaluate(np.array([t]))
        q = np.ascontiguousarray(sample.angles.reshape(1, 3))
        w = np.asarray(sample.omega).reshape(3)
        R = so3.rotations_batch(q)
        lr, J = legs.jacobian_batch(R, self.m, self.a)
        e = lr[0] - lengths
        self.integral += e * self.dt
        g, L = self.gains, self.legs
        v = J[0] @ w + g.position_gain * e + g.integral_gain * self.integral
        u = np.empty(4)
        for i in range(4):
            u[i] = L.spool_for_flow(L.Ap * v[i], pressures[i, 0], pressures[i, 1])
        np.clip(u, -1.0, 1.0, out=u)
        return ControlOutput(u, np.full(4, np.nan), q[0], None, "none")

"""The allocation cascade's fault monitor: residuals of what the controller knows, and the
decision which leg failed how.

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


:class:`FaultMonitor` keeps the residuals' state and decides; the cascade reconfigures on its
decision (module docstring of :mod:`~shoulder_opt.simulation.cascade`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numba
import numpy as np

from shoulder_opt._validation import require_type
from shoulder_opt.errors import ControlError
from shoulder_opt.hydraulics import P_AA, P_AP, P_BETA, HydraulicLeg, chamber_volumes, valve_flows
from shoulder_opt.simulation.gains import CascadeGains, positive

__all__ = [
    "LEAK_FIT_GAIN",
    "LEAK_MEMORY",
    "FaultMonitor",
    "Suspect",
    "bias_chamber",
    "implied_rates",
    "monitor_residuals",
]

_jit = numba.njit(cache=True, nogil=True, error_model="numpy")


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


@dataclass
class Suspect:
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


class FaultMonitor:
    """The fault monitor's residuals and decision (module docstring), one control sample at a time.

    Args:
        leg: the nominal :class:`~shoulder_opt.hydraulics.HydraulicLeg` (its parameter table and
            supply pressure). gains: the cascade's :class:`~shoulder_opt.simulation.gains.CascadeGains`
            (thresholds, windows, the momentum residual's bandwidth). dt: control period [s].

    Attributes:
        fault: the detected ``(leg, kind)`` or None (one fault at a time); fault_time: when [s];
            fault_onset: when its first evidence came [s]: the onset of the suspect held then, if
            any, but not later than the sample before ``fault_time`` (a lock found by the
            one-sample test happened in that sample).
        suspect: the leg the torque residual isolated while its fault is not decided yet (or None).
        momentum, residual: (3,) the generalised-momentum observer's state [N m s] and residual
            ``r`` [N m] (advanced by :func:`~shoulder_opt.simulation.pose_observer.euler_prediction`).
        implied_rate: (4, 2) piston rates the two chambers' continuity implies [m/s].
        pressure_bias: (4, 2) estimated pressure-sensor biases [Pa], subtracted from the readings.
        force_residual (4,) [N], leak_residual (4,) [m^3/s], leak_fit (4, 2), bias_seen (4, 5):
            the residuals of :func:`monitor_residuals`.
    """

    def __init__(self, leg: HydraulicLeg, gains: CascadeGains, dt: float) -> None:
        require_type(leg, HydraulicLeg, "leg", ControlError)
        require_type(gains, CascadeGains, "gains", ControlError)
        self.gains, self.dt = gains, positive(dt, "FaultMonitor.dt", "s")
        self._params = leg.parameter_table()
        self._low_pressure = 0.15 * leg.cylinder.supply_pressure  # a limp leg's chambers are below this [Pa]
        self.fault: tuple[int, str] | None = None
        self.fault_time: float | None = None
        self.fault_onset: float | None = None
        self.momentum: np.ndarray | None = None
        self.residual = np.zeros(3)
        self.force_residual = np.zeros(4)
        self.leak_residual = np.zeros(4)
        #: low-passed (residual * dp, dp^2) per leg: the leakage-coefficient fit (monitor_residuals)
        self.leak_fit = np.zeros((4, 2))
        #: per leg (t, steps (2), jumps (2)) of the last sample whose one chamber's reading stepped
        #: like a bias's (monitor_residuals)
        self.bias_seen = np.array([[-math.inf, 0.0, 0.0, 0.0, 0.0]] * 4)
        self.pressure_bias = np.zeros((4, 2))
        self._steps, self._jumps = np.zeros((4, 2)), np.zeros((4, 2))
        # the chambers' steps and jumps of the last samples (the residual's rise time, 1 / k_o): a
        # small bias's torque residual crosses its threshold some samples after the step
        n_hist = max(2, int(round(1.0 / (gains.momentum_bandwidth * dt))))
        self._step_history = np.zeros((n_hist, 2, 4, 2))  # [sample, steps / jumps, leg, chamber]
        self._count = np.zeros(3, dtype=int)
        self.suspect: Suspect | None = None
        self._cleared = -1  # a suspect cleared by its motion, not suspected again while the residual lasts
        self.implied_rate = np.zeros((4, 2))
        self._prev_p = np.zeros((4, 2))  # the last sample's (bias-corrected) pressures [Pa]
        self._started = False  # a previous sample exists

    def warm_up(self, lengths: np.ndarray, forces: np.ndarray, pressures: np.ndarray) -> None:
        """Compile / load the monitor's kernels now (not inside a control step), on copies."""
        e4, e42 = np.zeros(4), np.zeros((4, 2))
        bias_chamber(np.zeros(2), np.zeros(2), 1.0)
        monitor_residuals(
            self._params, e4, pressures, pressures.copy(), lengths, e4, forces, forces, self.dt, 0.1, 1e6,
            e4.copy(), e4.copy(), e42.copy(), 1.0, 1.0, e42.copy(), e42.copy(), e42.copy(), 0.0, 1.0,
            np.zeros((4, 5)),
        )  # fmt: skip

    def update(
        self,
        k: int,
        t: float,
        p: np.ndarray,
        rates: np.ndarray,
        lengths: np.ndarray,
        J: np.ndarray,
        spool: np.ndarray,
        forces_prev: np.ndarray | None,
        measured: np.ndarray,
        plan_rate: np.ndarray,
    ) -> tuple[int, str] | None:
        """One control sample ``k`` at ``t`` [s]: update the residuals and return the fault
        ``(leg, kind)`` confirmed in this sample (then :attr:`fault`), else None.

        Args:
            p: (4, 2) the bias-corrected chamber pressures [Pa]. rates: (4,) the estimated leg rates
            [m/s]. lengths: (4,) measured [m]. J: (4, 3) the estimate's Jacobian [m/rad]. spool: (4,)
            the controller's valve model's mean spool over the last sample [1]. forces_prev: (4,)
            the last sample's force set-points [N] (None before the first). measured: (4,) the
            measured leg forces [N]. plan_rate: (4,) the planned leg rates of the last sample [m/s].
        """
        g, dt = self.gains, self.dt
        found: tuple[int, str] | None = None
        if not self._started or forces_prev is None:  # the first sample: nothing to compare yet
            self._prev_p[:] = p
            self._started = True
        else:
            # force residual (a limp leg), the piston rate each chamber's continuity implies (valve
            # flow minus the compressibility term, over the area: a direct measurement of a leg's
            # motion) and the continuity residual (a leak)
            residuals = monitor_residuals(
                self._params, spool, p, self._prev_p, lengths, rates, forces_prev, measured, dt,
                min(1.0, dt * g.momentum_bandwidth), self._low_pressure, self.force_residual, self.leak_residual,
                self.leak_fit, g.leak_coefficient, g.leak_fit_flow, self.implied_rate, self._steps, self._jumps, t,
                g.bias_step, self.bias_seen,
            )  # fmt: skip
            found = self._decide(k, t, J, plan_rate, *residuals)
        self._step_history[k % len(self._step_history), 0] = self._steps
        self._step_history[k % len(self._step_history), 1] = self._jumps
        return found

    def _decide(
        self, k: int, t: float, J: np.ndarray, plan_rate: np.ndarray, worst: int, short: float, leak: int,
        leak_value: float, fit_leg: int,
    ) -> tuple[int, str] | None:  # fmt: skip
        """The fault confirmed in sample ``k`` at ``t`` [s] from this sample's residuals (the values
        :func:`monitor_residuals` returns), or None; updates the suspect and the counters."""
        g, dt = self.gains, self.dt
        if self.fault is not None or t < 0.2:  # one fault at a time; let the start transient settle
            return None
        n_conf = max(1, int(round(g.confirm_time / dt)))
        r = self.residual
        rn = math.sqrt(float(r @ r))
        candidate: tuple[int, str] | None = None
        # torque residual along one leg's row: a locked leg or a biased sensor. Which one is
        # decided from the evidence (`Suspect`): a biased sensor steps one chamber's reading, a
        # lock steps neither and stops the leg although the plan moves it
        if rn > g.torque_threshold:
            fits = [np.linalg.norm(r - J[i] * (J[i] @ r) / (J[i] @ J[i])) / rn for i in range(4)]
            i = int(np.argmin(fits))
            if self.suspect is None and fits[i] < 0.35 and i != self._cleared:
                # the largest step of the two chambers' disagreement around the onset: (steps, jumps)
                h = self._step_history
                h[k % len(h), 0], h[k % len(h), 1] = self._steps, self._jumps  # this sample's
                m = int(np.argmax(np.abs(h[:, 0, i, 0])))
                rows = np.array([f < 0.35 for f in fits])  # near-parallel rows fit as well
                steps, jumps = h[m, 0, i].copy(), h[m, 1, i].copy()
                seen = self.bias_seen[i]
                if t - seen[0] <= LEAK_MEMORY and abs(seen[1]) > abs(steps[0]):
                    # a small bias's residual can cross the threshold later than the history reaches
                    steps, jumps = seen[1:3].copy(), seen[3:5].copy()
                self.suspect = Suspect(i, t, steps, jumps, rows)
        else:
            self._cleared = -1  # the residual that cleared a leg has gone
            if self.suspect is not None and not (self.suspect.held or self.suspect.biased):
                self.suspect = None  # a step that is no bias (a burst hose drops both chambers) and no lock
        sus = self.suspect
        if sus is not None:
            i = sus.leg
            waited = t - sus.onset
            sus.planned += plan_rate * dt
            if t > sus.onset:  # from the sample after the onset (a bias is a step of one chamber's reading)
                sus.moved += self.implied_rate * dt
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
        moving = np.abs(plan_rate)
        still = np.flatnonzero((np.abs(self.implied_rate).max(axis=1) < 0.5 * moving) & (moving > g.lock_rate))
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
            found = (i, "sensor_bias" if t - self.bias_seen[i, 0] <= LEAK_MEMORY else "leaking")
        if found is None:
            return None
        self.fault, self.fault_time = found, t
        i, kind = found
        # the first evidence: a suspect's onset (any leg's: near-parallel rows find another), not
        # later than the sample before (a lock the one-sample test finds happened in that sample)
        live = self.suspect  # None if it was cleared in this sample
        self.fault_onset = t - dt if live is None else min(live.onset, t - dt)
        self.suspect = None
        if kind == "sensor_bias":
            # the biased chamber is the one whose reading jumped; its bias the step that explains
            # the two chambers' disagreement at that sample (the suspect's, or the last bias-like one)
            steps, jumps = (
                (sus.steps, sus.jumps) if sus is not None else (self.bias_seen[i, 1:3], self.bias_seen[i, 3:5])
            )
            c = int(np.argmax(np.abs(jumps)))
            step = float(steps[c])
            self.pressure_bias[i, c] += step
            self._prev_p[i, c] -= step
        return found

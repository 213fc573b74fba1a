"""The allocation cascade, the controller of the physical plant (the baseline is
:class:`~shoulder_opt.simulation.servos.IndependentServos`).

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
   that gives ``fdot_ref`` at the measured pressures, the leg's length and its estimated rate (the
   continuity equations with the orifice law inverted exactly,
   :func:`~shoulder_opt.simulation.force_control.spool_for_force_rate`: the load-flow
   feed-forward ``A ldot`` is part of the inversion), so that ``w_f`` is the force-loop bandwidth
   whatever the spool's operating point; anti-windup on the integral.

Fault monitor (:class:`~shoulder_opt.simulation.fault_monitor.FaultMonitor`, cascade only): a
momentum residual, the piston rate each chamber's continuity implies, a force residual and a
continuity residual tell a locked leg, a biased pressure sensor, a limp leg and a leak apart.

On detection: stuck and limp legs leave the allocator (``failed=``, set-point 0; a locked leg's
valve closed) and the MPC (``set_leg_failure``: stuck ``J_i omega = 0``, limp removed); with a lock
the working legs keep the preload through the null vector (the lock takes any force along its
leg); a sensor bias is subtracted from that chamber's reading; a leak is flagged only (the leg's
force loop makes up the leaking flow). With ``fault_reaction="hold"`` the cascade then holds the
pose it estimated at the detection (a safe stop; the reference is not followed any more), with
``"track"`` (default) it goes on tracking the reference, or the part of it the remaining legs
reach.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from shoulder_opt import so3
from shoulder_opt._validation import as_vector, require_type
from shoulder_opt.allocation import AllocationSpec, ForceAllocator
from shoulder_opt.dynamics import PlatformDynamics, torque_into
from shoulder_opt.errors import ControlError
from shoulder_opt.hydraulics import HydraulicLeg, leg_forces, spool_means
from shoulder_opt.kinematics import HydraulicShoulder
from shoulder_opt.mpc import TrackingMPC
from shoulder_opt.simulation.fault_monitor import FaultMonitor
from shoulder_opt.simulation.force_control import ControlOutput, NominalLeg, force_commands
from shoulder_opt.simulation.gains import CascadeGains, positive
from shoulder_opt.simulation.pose_observer import PoseObserver, euler_prediction, lock_velocity, observer_step
from shoulder_opt.trajectories import Trajectory

__all__ = ["FAULT_REACTIONS", "AllocationCascade"]

#: what the cascade does after it detects a fault: go on tracking the reference, or hold still
FAULT_REACTIONS = ("track", "hold")

_SPOOL_SUBSTEPS = 8  # steps of the controller's valve model per control sample

_jit = numba.njit(cache=True, nogil=True, error_model="numpy")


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


class AllocationCascade:
    """MPC -> computed torque + SO(3) PD -> ForceAllocator -> per-leg force control (module docstring).

    Args:
        robot, dynamics: the model the controller believes (mass properties incl. payload, gravity).
        mpc: :class:`~shoulder_opt.mpc.TrackingMPC` (its ``dt`` is the MPC period).
        trajectory: the reference. dt: control period [s] (default 1e-3).
        leg: the nominal :class:`~shoulder_opt.hydraulics.HydraulicLeg`. gains: :class:`CascadeGains`.
        angles: initial estimate (3,) [rad]. detect_faults: run the fault monitor (default True).
        fault_reaction: after a detected fault, ``"track"`` (default) the reference (the part of it
            the working legs reach), or ``"hold"`` the pose estimated at the detection.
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
        fault_reaction: str = "track",
    ) -> None:
        leg = HydraulicLeg() if leg is None else leg
        gains = CascadeGains() if gains is None else gains
        for value, cls, name in (
            (robot, HydraulicShoulder, "robot"),
            (dynamics, PlatformDynamics, "dynamics"),
            (mpc, TrackingMPC, "mpc"),
            (trajectory, Trajectory, "trajectory"),
            (leg, HydraulicLeg, "leg"),
            (gains, CascadeGains, "gains"),
        ):
            require_type(value, cls, name, ControlError)
        if not isinstance(detect_faults, bool):
            raise ControlError(f"detect_faults must be True or False, got {detect_faults!r}")
        if fault_reaction not in FAULT_REACTIONS:
            raise ControlError(f"fault_reaction must be one of {FAULT_REACTIONS}, got {fault_reaction!r}")
        self.fault_reaction = fault_reaction
        # the pose held after a fault [rad]: for good with fault_reaction "hold"; with "track", after
        # a lock, until the sample _resume (CascadeGains.lock_settle_time after the detection)
        self.hold_angles: np.ndarray | None = None
        self._resume: int | None = None
        self.robot, self.dynamics, self.mpc, self.trajectory = robot, dynamics, mpc, trajectory
        # the mass properties (derived properties of PlatformDynamics, computed once here)
        self._inertia_body = np.array(dynamics.inertia_body)
        self._first_moment = np.array(dynamics.first_moment)
        self._gravity = np.array(dynamics.gravity)
        self._mass = (self._inertia_body, self._first_moment, self._gravity)
        self.dt = positive(dt, "dt", "s")
        ratio = mpc.dt / self.dt
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ControlError(f"the MPC period {mpc.dt} s must be a multiple of the control period {self.dt} s")
        self.mpc_every = int(round(ratio))
        self.legs = NominalLeg(leg)
        self.gains = g = gains
        q0 = trajectory.angles(0.0) if angles is None else as_vector(angles, 3, "angles", "rad", ControlError)
        self.observer = PoseObserver(robot, q0, self.dt, g.observer_bandwidth, g.disturbance_bandwidth)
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
        self.monitor = FaultMonitor(self.legs.leg, g, self.dt)
        self._plan_rate = np.zeros(4)  # planned leg rates of the last sample [m/s]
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
        spool_means(self._params, np.zeros(4), np.zeros((4, 2)), self.dt, _SPOOL_SUBSTEPS, np.empty(4))
        self.monitor.warm_up(lengths, f, p)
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
        """One sample of the fault monitor; on a fault confirmed in this sample, reconfigure."""
        found = self.monitor.update(
            self.k, t, p, rates, lengths, self.observer.J, self._spool, self.forces_prev, self._f_meas, self._plan_rate
        )
        if found is None:
            return
        i, kind = found
        if self.fault_reaction == "hold":  # from this sample's MPC on, plan to stand still here
            self.hold_angles = self.observer.angles.copy()
            self._mpc_phase = self.k
        if kind == "sensor_bias":  # the monitor corrects the reading from this sample on
            self._f_int[:] = 0.0  # the force loops integrated the wrong reading
        elif kind in ("stuck", "limp"):
            onset = self.monitor.fault_onset
            left = 0.0 if onset is None else self.gains.lock_settle_time - (t - onset)
            if kind == "stuck" and self.fault_reaction == "track" and left > 0.5 * self.dt:
                # first stop the spin the lock's impact gave the platform (over lock_settle_time
                # from the lock's first evidence; a lock found late has settled), then track
                self.hold_angles = self.observer.angles.copy()
                forever = left >= 2**62 * self.dt  # a huge one holds for good (no overflow)
                self._resume = self.k + (2**62 if forever else round(left / self.dt))
            self.mpc.set_leg_failure(i, kind)
            self.R_d = self.observer.R.copy()  # re-plan from where the platform is, in this sample
            self._mpc_phase = self.k
        # a leak is flagged only: the leg still builds its force (its force loop makes up the
        # leaking flow), dropping it would leave three legs without preload freedom

    @property
    def fault(self) -> tuple[int, str] | None:
        """The fault the monitor detected, ``(leg, kind)``, or None."""
        return self.monitor.fault

    # ------------------------------------------------------------------ step
    def update(self, t: float, lengths: np.ndarray, pressures: np.ndarray) -> ControlOutput:
        """One control sample at time ``t`` [s] from the measured lengths (4,) [m] and pressures (4, 2) [Pa]."""
        ob, g, dt = self.observer, self.gains, self.dt
        mon = self.monitor
        pressures = pressures - mon.pressure_bias
        ob.update(lengths, self.alpha_ff)
        locked = self.fault[0] if self.fault is not None and self.fault[1] == "stuck" else -1
        if locked >= 0:  # the lock keeps J_i omega = 0 (also how the platform moved at the lock)
            lock_velocity(ob.R, self._inertia_body, ob.J, locked, 0.0, ob.omega)
        elif mon.suspect is not None and mon.suspect.held:
            # a leg the torque residual isolated, a lock not told from a sensor bias yet: its rate
            # is the one its chambers' continuity measures (a lock's 0, a free leg's own), and
            # neither the estimate's prediction nor the command accelerate it
            locked = mon.suspect.leg
            rate_a, rate_b = mon.implied_rate[locked]
            if abs(rate_a - rate_b) < g.lock_rate / 3:  # when the chambers agree (not a burst hose's)
                lock_velocity(ob.R, self._inertia_body, ob.J, locked, 0.5 * (rate_a + rate_b), ob.omega)
        angles = ob.angles
        rates = ob.J @ ob.omega
        self._f_meas = self._measured_forces(pressures, rates)
        # the acceleration the measured forces give (the observer's next prediction) and the
        # torque they do not explain (the monitor's momentum residual)
        if mon.momentum is None:
            mon.momentum = ob.R @ self._inertia_body @ ob.R.T @ ob.omega
        euler_prediction(
            ob.R, self._inertia_body, self._first_moment, self._gravity, ob.omega, ob.J, self._f_meas, locked,
            g.momentum_bandwidth, dt, mon.momentum, mon.residual, self.alpha_ff,
        )  # fmt: skip
        if self.detect:
            self._monitor(t, pressures, rates, lengths)
            if locked < 0 and self.fault is not None and self.fault[1] == "stuck":
                locked = self.fault[0]  # found in this sample: its command already knows the lock
                lock_velocity(ob.R, self._inertia_body, ob.J, locked, 0.0, ob.omega)
            elif locked < 0 and mon.suspect is not None and mon.suspect.held:
                locked = mon.suspect.leg  # from this sample's command on (see above)
        if self._resume is not None and self.k >= self._resume:  # a lock's settling is over: track
            self.hold_angles, self._resume = None, None
            self._mpc_phase = self.k
        # MPC at its own rate, planning from the desired pose (the inner loops close the loop on
        # the measurement; R_d restarts from the estimate when the two drift apart, e.g. a fault)
        if (self.k - self._mpc_phase) % self.mpc_every == 0:
            drift = float(np.linalg.norm(so3.vectors_batch((self.R_d @ ob.R.T)[None], so3.ROTATION_VECTOR)[0]))
            if drift > g.replan_distance:
                self.R_d = ob.R.copy()
                self.mpc.reset()
            if self.hold_angles is None:
                ref = self.trajectory.horizon(t, self.mpc.dt, self.mpc.horizon)
            else:
                ref = np.repeat(self.hold_angles[None], self.mpc.horizon + 1, axis=0)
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

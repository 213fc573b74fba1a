"""Closed loop through the forces: a controller of :mod:`shoulder_opt.simulation.cascade` on the
:class:`~shoulder_opt.simulation.physical_plant.PhysicalPlant`, with the issue-14 metrics.

A :class:`PhysicalScenario` (a frozen value) says what is simulated: the reference, the duration,
the payload, the mounting, the sensor noise, a fault, the noise seed. :func:`run_physical` builds
the plant for it (MuJoCo + hydraulics), the controller (``leg_control="allocation"``: MPC ->
computed torque -> allocator -> force loops; ``"independent"``: four leg-length PI servos) with its
options, and runs them at the control rate; it returns a :class:`PhysicalResult` (time series and
the summary of :meth:`PhysicalResult.summary`).
"""

from __future__ import annotations

import dataclasses
import math
import time
import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from shoulder_opt import so3
from shoulder_opt._validation import as_finite_scalar, as_integer, read_only, require_type
from shoulder_opt.allocation import AllocationSpec, ForceAllocator
from shoulder_opt.dynamics import PlatformDynamics, RigidBody
from shoulder_opt.errors import ControlError, InputError
from shoulder_opt.hydraulics import HydraulicLeg
from shoulder_opt.kinematics import HydraulicShoulder, legs
from shoulder_opt.mpc import TrackingMPC, TrackingProblem
from shoulder_opt.simulation.cascade import FAULT_REACTIONS, AllocationCascade
from shoulder_opt.simulation.gains import CascadeGains, ServoGains, positive
from shoulder_opt.simulation.mujoco_model import MujocoOptions, MujocoShoulder, mount_gravity
from shoulder_opt.simulation.physical_plant import ActuatorFault, PhysicalPlant
from shoulder_opt.simulation.servos import IndependentServos
from shoulder_opt.trajectories import Trajectory

__all__ = ["LEG_CONTROLS", "PhysicalResult", "PhysicalScenario", "payload_body", "run_physical"]

LEG_CONTROLS = ("allocation", "independent")
#: payload masses [kg] the default CascadeGains were shown to work for (figure-eight, 0.25 m above C,
#: floor mount): below the first the force loops oscillate and the fault monitor raises false locks
TUNED_PAYLOAD = (1.0, 50.0)

#: largest payload mass [kg] and centre-of-mass distance from C [m] accepted
MAX_PAYLOAD_MASS, MAX_PAYLOAD_DISTANCE = 50.0, 1.0
SETTLE_TIME = 0.5  # metrics are taken after this [s]


def payload_body(mass: float, height: float = 0.25, radius: float = 0.05) -> RigidBody | None:
    """A payload: a solid sphere of ``mass`` [kg] and ``radius`` [m] centred ``height`` [m] above
    C along z of {B}; None for mass 0. Raises InputError outside ``0 <= mass <= 50 kg``,
    ``|height| <= 1 m``, ``0 < radius <= 1 m``."""
    m = as_finite_scalar(mass, "payload mass", "kg")
    hgt = as_finite_scalar(height, "payload height", "m")
    radius = as_finite_scalar(radius, "payload radius", "m")
    if not 0 < radius <= MAX_PAYLOAD_DISTANCE:
        raise InputError(f"payload radius must lie in (0, {MAX_PAYLOAD_DISTANCE:g}] m, got {radius} m")
    if not 0 <= m <= MAX_PAYLOAD_MASS:
        raise InputError(f"payload mass must lie in [0, {MAX_PAYLOAD_MASS:g}] kg, got {m}")
    if abs(hgt) > MAX_PAYLOAD_DISTANCE:
        raise InputError(f"payload centre of mass must lie within {MAX_PAYLOAD_DISTANCE:g} m of C, got {hgt} m")
    if m == 0:
        return None
    return RigidBody(m, np.array([0.0, 0.0, hgt]), np.eye(3) * 0.4 * m * radius**2)


@dataclass(frozen=True)
class PhysicalScenario:
    """What a physical closed loop simulates (validated here, once; the controller's options are
    :func:`run_physical`'s).

    Attributes:
        trajectory: the reference (:class:`~shoulder_opt.trajectories.Trajectory`); the plant
            starts at rest at its ``t = 0`` pose.
        duration: simulated time [s], > 0.
        payload: payload mass [kg] in [0, 50]; payload_height: its centre of mass above C along z
            of {B} [m], within 1 m (:func:`payload_body`).
        mount: ``"floor"``, ``"wall"`` or ``"ceiling"`` (the gravity direction).
        length_noise [m], pressure_noise [Pa]: sensor noise standard deviations, >= 0.
        fault: an :class:`~shoulder_opt.simulation.physical_plant.ActuatorFault` or None.
        seed: noise seed, an integer >= 0.
    """

    trajectory: Trajectory
    duration: float
    payload: float = 5.0
    payload_height: float = 0.25
    mount: str = "floor"
    length_noise: float = 1e-4
    pressure_noise: float = 1e4
    fault: ActuatorFault | None = None
    seed: int = 0

    def __post_init__(self) -> None:
        require_type(self.trajectory, Trajectory, "trajectory", ControlError)
        duration = as_finite_scalar(self.duration, "duration", "s", ControlError)
        if not duration > 0:
            raise ControlError(f"duration must be positive [s], got {duration:g} s")
        payload_body(self.payload, self.payload_height)  # its checks (InputError)
        mount_gravity(self.mount)  # its check (InputError)
        noise = {}
        for name, unit in (("length_noise", "m"), ("pressure_noise", "Pa")):
            noise[name] = as_finite_scalar(getattr(self, name), name, unit, ControlError)
            if noise[name] < 0:
                raise ControlError(f"{name} must be >= 0 [{unit}], got {noise[name]:g}")
        if self.fault is not None and not isinstance(self.fault, ActuatorFault):
            raise ControlError(f"fault must be an ActuatorFault or None, got {type(self.fault).__name__}")
        if self.fault is not None and not self.fault.time < duration:
            raise ControlError(
                f"the fault's time {self.fault.time:g} s is not within the run ({duration:g} s): it would never act"
            )
        seed = as_integer(self.seed, "seed", 0, error=ControlError)
        for name, value in (("duration", duration), *noise.items(), ("seed", seed)):
            object.__setattr__(self, name, value)
        for name in ("payload", "payload_height"):
            object.__setattr__(self, name, float(getattr(self, name)))

    def replace(self, **changes: Any) -> PhysicalScenario:
        """A copy with ``changes`` (validated again)."""
        return dataclasses.replace(self, **changes)


@dataclass(frozen=True)
class PhysicalResult:
    """A physical closed-loop run: time series at the control rate (leading axis K) and the setup.

    Attributes:
        times (K,) [s]; angles (the true pose at ``times``), reference (K, 3) [rad];
        tracking_error (K,) [rad] (SO(3) angle between the two at ``times``); allocated_forces
        (K, 4) [N] (the set-points of the sample at ``times``; NaN for the servos); realised_forces
        (K, 4) [N] (cylinder forces applied to the platform at the end of that sample, one
        ``control_dt`` later, as pressures, internal_force and supply_power); internal_force (K,)
        [N] (``n . f_realised``, n the unit null vector of J at the true pose then); pressures
        (K, 4, 2) [Pa]; commands (K, 4) [1];
        supply_power (K,) [W]; step_time (K,) [s] wall time per sample (controller + plant);
        controller_time (K,) [s] the controller's part (sensors, observer, MPC, allocation, force loops);
        flags (4, 2) cavitation / relief per leg; fault: the injected ActuatorFault or None;
        detected: ``(leg, kind, time)`` or None; setup: names and numbers of the run.
    """

    times: np.ndarray
    angles: np.ndarray
    reference: np.ndarray
    tracking_error: np.ndarray
    allocated_forces: np.ndarray
    realised_forces: np.ndarray
    internal_force: np.ndarray
    pressures: np.ndarray
    commands: np.ndarray
    supply_power: np.ndarray
    step_time: np.ndarray
    controller_time: np.ndarray
    flags: np.ndarray
    fault: ActuatorFault | None
    detected: tuple[int, str, float] | None
    setup: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name, value in vars(self).items():
            if isinstance(value, np.ndarray):
                object.__setattr__(self, name, read_only(value))

    def summary(self) -> dict[str, Any]:
        """The JSON summary (issue 14): metrics after the first 0.5 s, legs counted from 0."""
        t = self.times
        sel = t >= SETTLE_TIME
        if not sel.any():
            raise ControlError(f"the summary's metrics start after {SETTLE_TIME} s: the run lasted {t[-1] + 0.0:.3g} s")
        err = np.degrees(self.tracking_error[sel])
        working = [i for i in range(4) if self.fault is None or i != self.fault.leg or self.fault.kind == "sensor_bias"]
        fr = self.realised_forces[sel][:, working]
        fa = self.allocated_forces[sel][:, working]
        lam = self.internal_force[sel]
        p = self.pressures[sel]
        signs = np.sign(fr)
        changes = int(np.sum(signs[1:] * signs[:-1] < 0))
        if np.all(np.isfinite(fa)):
            rel = float(np.sqrt(np.mean((fr - fa) ** 2)) / max(np.sqrt(np.mean(fa**2)), 1e-12))
        else:
            rel = None
        st = self.step_time
        det = self.detected
        delay = None if det is None or self.fault is None else det[2] - self.fault.time
        return {
            "plant": "mujoco",
            "leg_control": self.setup.get("leg_control"),
            "tracking_rms_deg": float(np.sqrt(np.mean(err**2))),
            "tracking_max_deg": float(err.max()),
            "internal_force_mean_n": float(np.mean(lam)),
            "internal_force_max_n": float(np.max(np.abs(lam))),
            "preload_setpoint_n": self.setup.get("preload"),
            "min_leg_force_n": float(fr.min()),
            "force_tracking_rel_rms": rel,
            "pressure_min_pa": float(p.min()),
            "pressure_max_pa": float(p.max()),
            "force_sign_changes": changes,
            "cavitation_legs": [int(i) for i in np.flatnonzero(self.flags[:, 0])],
            "relief_legs": [int(i) for i in np.flatnonzero(self.flags[:, 1])],
            "supply_power_mean_w": float(np.mean(self.supply_power[sel])),
            "actuator_fault_leg": None if det is None else int(det[0]),
            "actuator_fault_kind": None if det is None else det[1],
            "actuator_fault_delay_s": None if delay is None else float(delay),
            "tracking_rms_after_fault_deg": (
                None
                if self.fault is None
                else float(np.sqrt(np.mean(np.degrees(self.tracking_error[t >= self.fault.time]) ** 2)))
            ),
            "real_time_factor": float((t[-1] + (t[1] - t[0] if len(t) > 1 else 0.0)) / max(st.sum(), 1e-12)),
            "step_median_ms": float(np.median(st) * 1e3),
            "step_p99_ms": float(np.percentile(st, 99) * 1e3),
            "controller_time_share": float(self.controller_time.sum() / max(st.sum(), 1e-12)),
        }


def run_physical(
    scenario: PhysicalScenario,
    leg_control: str = "allocation",
    *,
    control_dt: float = 1e-3,
    mpc_dt: float = 0.01,
    horizon: int = 20,
    solver: str = "osqp",
    gains: CascadeGains | None = None,
    servo_gains: ServoGains | None = None,
    detect_faults: bool = True,
    fault_reaction: str = "track",
    mujoco_options: MujocoOptions | None = None,
    hydraulic_substeps: int = 2,
    leg: HydraulicLeg | None = None,
    robot: HydraulicShoulder | None = None,
) -> PhysicalResult:
    """Run the physical closed loop of ``scenario`` (see the module docstring).

    Args:
        scenario: :class:`PhysicalScenario`, what is simulated; the plant starts at rest at the
            reference's ``t = 0`` pose, holding it with the forces the allocator gives for the
            static torque there.
        leg_control: ``"allocation"`` (the cascade) or ``"independent"`` (four leg servos).
        control_dt [s]: the control period, a whole number of physics steps
            (``mujoco_options.timestep``); the run has ``floor(duration / control_dt)`` samples.
        mpc_dt [s] (a multiple of control_dt), horizon, solver: the MPC's period, horizon and QP
            backend (allocation cascade only).
        gains: :class:`CascadeGains` (with ``"independent"`` only its ``preload`` applies: the
            initial holding forces, the same as the cascade's); servo_gains: :class:`ServoGains`
            (independent servos only).
        detect_faults: run the cascade's fault monitor (default True; the servos detect nothing).
        fault_reaction: what the cascade does after a detected fault: ``"track"`` (default) goes on
            tracking the reference (the part the working legs reach), ``"hold"`` holds the pose
            estimated at the detection. The tracking error is against the reference either way.
        mujoco_options, hydraulic_substeps, leg: plant numerics and hydraulics. robot: the
            kinematic model (default geometry).
    Raises:
        ControlError / InputError: a bad argument, or one the chosen ``leg_control`` would ignore.
    """
    require_type(scenario, PhysicalScenario, "scenario", ControlError)
    trajectory, duration, fault = scenario.trajectory, scenario.duration, scenario.fault
    if leg_control not in LEG_CONTROLS:
        raise ControlError(f"leg_control must be one of {LEG_CONTROLS}, got {leg_control!r}")
    if servo_gains is not None and leg_control != "independent":
        raise ControlError("servo_gains are the independent servos' gains: give them with leg_control='independent'")
    if leg_control == "independent":
        mpc_only = {"mpc_dt": (mpc_dt, 0.01), "horizon": (horizon, 20), "solver": (solver, "osqp")}
        ignored = [name for name, (value, default) in mpc_only.items() if value != default]
        if ignored:
            raise ControlError(
                f"{', '.join(ignored)}: the MPC's settings, used only with leg_control='allocation' "
                "(the independent servos track the reference's IK directly)"
            )
    if fault_reaction not in FAULT_REACTIONS:
        raise ControlError(f"fault_reaction must be one of {FAULT_REACTIONS}, got {fault_reaction!r}")
    if fault_reaction != "track" and (leg_control != "allocation" or not detect_faults):
        raise ControlError(
            f"fault_reaction={fault_reaction!r} acts on a detected fault: it needs leg_control='allocation' "
            "and detect_faults=True (the independent servos detect nothing)"
        )
    if not isinstance(detect_faults, bool):
        raise ControlError(f"detect_faults must be True or False, got {detect_faults!r}")
    control_dt = positive(control_dt, "control_dt", "s")
    n_samples = math.floor(duration / control_dt + 1e-9)
    if n_samples < 1:
        raise ControlError(f"duration must be at least one control period ({control_dt:g} s), got {duration:g} s")
    robot = HydraulicShoulder() if robot is None else robot
    leg = HydraulicLeg() if leg is None else leg
    gains = CascadeGains() if gains is None else gains
    require_type(robot, HydraulicShoulder, "robot", ControlError)
    require_type(leg, HydraulicLeg, "leg", ControlError)
    require_type(gains, CascadeGains, "gains", ControlError)
    if leg_control == "allocation" and gains == CascadeGains() and scenario.payload < TUNED_PAYLOAD[0]:
        warnings.warn(
            f"payload {scenario.payload:g} kg: the default CascadeGains are tuned for payloads of "
            f"{TUNED_PAYLOAD[0]:g}-{TUNED_PAYLOAD[1]:g} kg; below that the force loops oscillate and the fault "
            "monitor reports locks that are not there (0.3 kg on the figure-eight: 9.8 deg RMS after a false "
            "lock; docs/physical_plant.md). Tune CascadeGains for it, or expect that.",
            RuntimeWarning,
            stacklevel=2,
        )
    if servo_gains is not None:
        require_type(servo_gains, ServoGains, "servo_gains", ControlError)
    if mujoco_options is not None:
        require_type(mujoco_options, MujocoOptions, "mujoco_options", ControlError)
    dyn = PlatformDynamics(
        payload=payload_body(scenario.payload, scenario.payload_height), gravity=mount_gravity(scenario.mount)
    )
    q0 = np.asarray(trajectory.angles(0.0), dtype=float)
    hold = ForceAllocator(robot, AllocationSpec(objective="preload", preload=gains.preload, actuators=leg.cylinder))
    f0 = np.array(hold.solve(q0, dyn.torque(q0, np.zeros(3), np.zeros(3))).forces)
    body = MujocoShoulder(robot, dyn, mujoco_options)
    body.set_state(q0, np.zeros(3))
    plant = PhysicalPlant(
        body, leg, hydraulic_substeps, f0, scenario.length_noise, scenario.pressure_noise, scenario.seed
    )
    plant.steps_in(control_dt, "control_dt")  # the control period is a whole number of physics steps
    ctl: AllocationCascade | IndependentServos
    if leg_control == "allocation":
        mpc = TrackingMPC(robot, TrackingProblem(horizon=horizon, dt=mpc_dt, actuators=leg.cylinder), solver=solver)
        ctl = AllocationCascade(robot, dyn, mpc, trajectory, control_dt, leg, gains, q0, detect_faults, fault_reaction)
    else:
        ctl = IndependentServos(robot, trajectory, control_dt, leg, servo_gains)
    K = n_samples
    times = np.arange(K) * control_dt
    rec_q, rec_ref = np.empty((K, 3)), trajectory.sample(times)
    rec_fa, rec_fr, rec_lam = np.empty((K, 4)), np.empty((K, 4)), np.empty(K)
    rec_p, rec_u, rec_pw, rec_t = np.empty((K, 4, 2)), np.empty((K, 4)), np.empty(K), np.empty(K)
    rec_tc = np.empty(K)
    m = np.ascontiguousarray(robot.moving_points, dtype=np.float64)
    a = np.ascontiguousarray(robot.base_points, dtype=np.float64)
    R0 = plant.body.rotation  # the recording's kernels, loaded before the first sample
    legs.minors_null_batch(legs.jacobian_batch(R0[None], m, a)[1])
    so3.vectors_batch(R0[None])
    injected = False
    e_prev = 0.0
    detected: tuple[int, str, float] | None = None
    for k in range(K):
        t = times[k]
        # the pose at the sample's time, as the reference is (recorded after the advance, it was the
        # pose at t + control_dt: the tracking error held a sample of motion, 0.071 against 0.040 deg
        # RMS on the 4 s scenario; the kinematic loop records before its advance too)
        rec_q[k] = so3.vectors_batch(plant.body.rotation[None])[0]
        t0 = time.perf_counter()
        if fault is not None and not injected and t >= fault.time - 1e-12:
            plant.apply_fault(fault)
            injected = True
        lm, pm = plant.measure()
        out = ctl.update(t, lm, pm)
        t1 = time.perf_counter()
        plant.advance(out.command, control_dt)
        rec_t[k] = time.perf_counter() - t0
        rec_tc[k] = t1 - t0
        if detected is None and out.fault is not None:
            detected = (out.fault[0], out.fault[1], float(t))
        R = plant.body.rotation
        rec_fa[k], rec_fr[k], rec_u[k] = out.forces, plant.forces, out.command
        rec_p[k] = plant.state[:, :2]
        J = legs.jacobian_batch(R[None], m, a)[1]
        n = legs.minors_null_batch(J)[1][0]
        rec_lam[k] = float(n @ plant.forces)
        e_now = float(plant.supply_energy.sum())
        rec_pw[k] = (e_now - e_prev) / control_dt
        e_prev = e_now
    Rt = so3.rotations_batch(rec_q)
    lim = robot.geometry.workspace_limit
    Rr = so3.rotations_batch(np.ascontiguousarray(np.clip(rec_ref, -lim, lim)))
    err = so3.angles_between_batch(Rt, Rr)
    setup = {
        "leg_control": leg_control,
        "payload_kg": scenario.payload,
        "payload_height_m": scenario.payload_height,
        "mount": scenario.mount,
        "seed": scenario.seed,
        "preload": gains.preload if leg_control == "allocation" else None,
        "fault_reaction": fault_reaction if leg_control == "allocation" else None,
        "control_dt": control_dt,
        "mpc_dt": mpc_dt if leg_control == "allocation" else None,
        "physics_dt": plant.h,
        "hydraulic_substeps": hydraulic_substeps,
        "length_noise": scenario.length_noise,
        "pressure_noise": scenario.pressure_noise,
        "supply_pressure": leg.cylinder.supply_pressure,
        "tank_pressure": leg.cylinder.tank_pressure,
    }
    return PhysicalResult(
        times,
        rec_q,
        rec_ref,
        err,
        rec_fa,
        rec_fr,
        rec_lam,
        rec_p,
        rec_u,
        rec_pw,
        rec_t,
        rec_tc,
        plant.flags.copy(),
        fault,
        detected,
        setup,
    )

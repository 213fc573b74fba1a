"""The physical plant: MuJoCo rigid body + four legs' hydraulics + sensors + actuator faults.

Per physics step ``h`` (:attr:`MujocoOptions.timestep`): the cylinder forces from the chamber
pressures and the leg rates (:func:`shoulder_opt.hydraulics.leg_forces`) are the tendon actuator
forces of ``mj_step`` (velocities then positions, semi-implicit Euler); then the hydraulics are
advanced over ``h`` with the new leg rates (:func:`shoulder_opt.hydraulics.advance_legs`,
``hydraulic_substeps`` sub-steps). The valve commands are held over a control sample.

Sensors: the four leg lengths and the 8 chamber pressures, with Gaussian noise (standard
deviations ``length_noise`` [m], ``pressure_noise`` [Pa]) and an optional pressure-sensor bias.

Faults (:class:`ActuatorFault`): ``stuck`` (the leg is mechanically locked at its length),
``limp`` (burst hose / valve open to tank: no force), ``leaking`` (large internal leakage),
``sensor_bias`` (the piston-side pressure sensor of the leg reads ``bias`` Pa high).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from shoulder_opt._validation import as_finite_scalar, as_integer, as_vector, require_type
from shoulder_opt.errors import InputError
from shoulder_opt.hydraulics import (
    FAULT_LEAKING,
    FAULT_LIMP,
    FAULT_NONE,
    HydraulicLeg,
    advance_legs,
    chamber_energy,
    leg_forces,
)
from shoulder_opt.simulation.mujoco_model import MujocoShoulder

__all__ = ["FAULT_KINDS", "ActuatorFault", "PhysicalPlant"]

FAULT_KINDS = ("stuck", "limp", "leaking", "sensor_bias")
_CODES = {"stuck": FAULT_NONE, "limp": FAULT_LIMP, "leaking": FAULT_LEAKING, "sensor_bias": FAULT_NONE}


#: pressure-sensor offset of a ``sensor_bias`` fault when none is given [Pa]
DEFAULT_SENSOR_BIAS = 1.0e6


@dataclass(frozen=True)
class ActuatorFault:
    """Leg ``leg`` (0..3) develops fault ``kind`` (:data:`FAULT_KINDS`) at ``time`` [s];
    ``bias`` [Pa] is the pressure-sensor offset of ``sensor_bias`` (None: 1 MPa); the other kinds
    take no bias (None)."""

    leg: int
    kind: str
    time: float
    bias: float | None = None

    def __post_init__(self) -> None:
        if isinstance(self.leg, bool) or not isinstance(self.leg, (int, np.integer)) or not 0 <= self.leg < 4:
            raise InputError(f"ActuatorFault.leg must be an integer in 0..3, got {self.leg!r}")
        if self.kind not in FAULT_KINDS:
            raise InputError(f"ActuatorFault.kind must be one of {FAULT_KINDS}, got {self.kind!r}")
        t = as_finite_scalar(self.time, "ActuatorFault.time", "s")
        if t < 0:
            raise InputError(f"ActuatorFault.time must be >= 0 [s], got {t}")
        object.__setattr__(self, "time", t)
        if self.kind != "sensor_bias":
            if self.bias is not None:
                raise InputError(f"ActuatorFault.bias is the offset of a sensor_bias fault, not of {self.kind!r}")
            return
        bias = DEFAULT_SENSOR_BIAS if self.bias is None else as_finite_scalar(self.bias, "ActuatorFault.bias", "Pa")
        object.__setattr__(self, "bias", bias)


class PhysicalPlant:
    """MuJoCo shoulder driven by the legs' hydraulics.

    Args:
        body: the :class:`~shoulder_opt.simulation.mujoco_model.MujocoShoulder` (kinematics, mass
            properties with the payload, gravity, MuJoCo options, initial pose).
        leg: :class:`~shoulder_opt.hydraulics.HydraulicLeg` (the same for the four legs).
        hydraulic_substeps: hydraulic sub-steps per physics step (default 2).
        initial_forces: (4,) [N]: the chambers start at the pressures that hold the platform still
            with these forces (None: null pressures).
        length_noise [m], pressure_noise [Pa]: sensor noise standard deviations. seed: noise seed.
    """

    def __init__(
        self,
        body: MujocoShoulder,
        leg: HydraulicLeg | None = None,
        hydraulic_substeps: int = 2,
        initial_forces: ArrayLike | None = None,
        length_noise: float = 0.0,
        pressure_noise: float = 0.0,
        seed: int = 0,
    ) -> None:
        require_type(body, MujocoShoulder, "body")
        self.leg = HydraulicLeg() if leg is None else leg
        require_type(self.leg, HydraulicLeg, "leg")
        as_integer(hydraulic_substeps, "hydraulic_substeps", 1)
        self.length_noise = as_finite_scalar(length_noise, "length_noise", "m")
        self.pressure_noise = as_finite_scalar(pressure_noise, "pressure_noise", "Pa")
        if self.length_noise < 0 or self.pressure_noise < 0:
            raise InputError("length_noise and pressure_noise must be >= 0 [m, Pa]")
        self.body = body
        self.robot, self.dynamics = body.robot, body.dynamics
        g, lo, hi = body.robot.geometry, self.leg.closed_length, self.leg.closed_length + self.leg.stroke
        if g.stroke_min < lo - 1e-9 or g.stroke_max > hi + 1e-9:
            # the chambers would see a piston clipped to its stroke while the leg moved on
            raise InputError(
                f"the legs' stroke [{g.stroke_min:g}, {g.stroke_max:g}] m (the robot's geometry) is not within the "
                f"cylinders' [{lo:g}, {hi:g}] m (HydraulicLeg closed_length, closed_length + stroke)"
            )
        self.h = self.body.timestep
        self.substeps = hydraulic_substeps
        self.params = self.leg.parameter_table()
        self.state = self.leg.initial_state()
        if initial_forces is not None:
            self.set_forces_at_rest(initial_forces)
        self.faults = np.zeros(4, dtype=np.int64)
        self.flags = np.zeros((4, 2), dtype=np.int64)
        self.supply_energy = np.zeros(4)
        self.forces = np.zeros(4)  # cylinder forces applied over the last physics step [N]
        self.sensor_bias = np.zeros((4, 2))
        self.stuck: int | None = None
        self.time = 0.0
        self._rng = np.random.default_rng(as_integer(seed, "seed", 0))
        self._rates = np.zeros(4)
        self._lengths = np.array(self.body.lengths)  # leg lengths at the start of a physics step [m]
        # compile / load the kernels now (advance_legs on copies: the plant's state is not touched)
        leg_forces(self.params, self.state, self._rates, self.forces)
        chamber_energy(self.params, self.state, self._lengths)
        advance_legs(
            self.params, self.state.copy(), np.zeros(4), self._lengths.copy(), np.zeros(4), self.h, self.substeps,
            self.faults.copy(), self.flags.copy(), self.supply_energy.copy(),
        )  # fmt: skip

    def set_forces_at_rest(self, forces: ArrayLike) -> None:
        """Chamber pressures giving ``forces`` (4,) [N] at rest around the null pressure level:
        ``p_A A_p - p_B A_a = f`` with ``p_A A_p + p_B A_a`` at its null value."""
        f = as_vector(forces, 4, "initial_forces", "N")
        c = self.leg.cylinder
        p0 = self.leg.null_pressures()[0]
        s = p0 * (c.piston_area + c.annulus_area)
        pA, pB = (s + f) / (2 * c.piston_area), (s - f) / (2 * c.annulus_area)
        if np.any(np.minimum(pA, pB) < 0.0) or np.any(np.maximum(pA, pB) > c.supply_pressure):
            ps = c.supply_pressure
            lo, hi = max(-s, s - 2 * ps * c.annulus_area), min(s, 2 * ps * c.piston_area - s)
            raise InputError(
                f"initial_forces {f.tolist()} N need chamber pressures outside [0, supply = {c.supply_pressure:g}] Pa "
                f"at rest; each must lie in [{lo:.6g}, {hi:.6g}] N"
            )
        self.state[:, 0], self.state[:, 1] = pA, pB
        self.state[:, 2:] = 0.0

    # -------------------------------------------------------------- faults
    def apply_fault(self, fault: ActuatorFault) -> None:
        """Start ``fault`` now."""
        i = fault.leg
        if fault.kind == "stuck":
            self.body.lock_leg(i)
            self.stuck = i
        elif fault.kind == "sensor_bias":
            self.sensor_bias[i, 0] = fault.bias
        else:
            self.faults[i] = _CODES[fault.kind]

    # -------------------------------------------------------------- sensors
    @property
    def lengths(self) -> np.ndarray:
        """True leg lengths (4,) [m]."""
        return self.body.data.ten_length.copy()

    @property
    def pressures(self) -> np.ndarray:
        """True chamber pressures (4, 2) [Pa]: ``[:, 0]`` piston side, ``[:, 1]`` rod side."""
        return self.state[:, :2].copy()

    def measure(self) -> tuple[np.ndarray, np.ndarray]:
        """``(lengths (4,) [m], pressures (4, 2) [Pa])`` as the sensors read them (noise, bias)."""
        lm = self.body.data.ten_length + (self._rng.normal(0.0, self.length_noise, 4) if self.length_noise else 0.0)
        pm = self.state[:, :2] + self.sensor_bias
        if self.pressure_noise:
            pm = pm + self._rng.normal(0.0, self.pressure_noise, (4, 2))
        return np.array(lm), np.array(pm)

    # -------------------------------------------------------------- stepping
    def advance(self, command: np.ndarray, duration: float) -> None:
        """Hold the valve commands (4,) [1] (finite; the valves clip them to [-1, 1]) for
        ``duration`` [s], a whole number ``n >= 1`` of physics steps ``h`` (to 1e-9 relative: the
        plant's clock and the caller's must stay the same)."""
        if not (type(command) is np.ndarray and command.dtype == np.float64 and command.shape == (4,)):
            command = as_vector(command, 4, "command", "1")
        elif not np.isfinite(command).all():
            raise InputError(f"command must be finite [1], got {command.tolist()}")
        n = self.steps_in(duration)
        d = self.body.data
        body = self.body
        P, S = self.params, self.state
        ctrl, ten_length, ten_velocity, lengths = d.ctrl, d.ten_length, d.ten_velocity, self._lengths
        step, h, m = body.step, self.h, self.substeps
        faults, flags, energy = self.faults, self.flags, self.supply_energy
        for _ in range(n):
            # at the current state (the body keeps its derived quantities current, see MujocoShoulder.step)
            leg_forces(P, S, ten_velocity, ctrl)  # the cylinder forces are the tendon actuators' controls
            lengths[:] = ten_length
            step()
            advance_legs(P, S, command, lengths, ten_velocity, h, m, faults, flags, energy)
        self.forces[:] = ctrl
        self.time += n * self.h

    def steps_in(self, duration: float, name: str = "duration") -> int:
        """The number of physics steps in ``duration`` [s]; InputError (naming ``name``) unless it
        is a whole number >= 1."""
        d = as_finite_scalar(duration, name, "s")
        n = round(d / self.h)
        if n < 1 or abs(n * self.h - d) > 1e-9 * d:
            raise InputError(
                f"{name} must be a whole number (>= 1) of physics steps h = {self.h:g} s, got {d:g} s "
                f"({d / self.h:.6g} steps): choose the control period and MujocoOptions.timestep to match"
            )
        return n

    def energy(self) -> float:
        """Mechanical (kinetic + gravity) plus stored fluid energy [J] (see :func:`chamber_energy`)."""
        pot, kin = self.body.energy()
        return pot + kin + chamber_energy(self.params, self.state, self.body.data.ten_length)

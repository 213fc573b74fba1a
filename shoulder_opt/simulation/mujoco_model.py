"""Rigid-body model of the shoulder in MuJoCo: fixed base, platform on a ball joint, four tendon legs.

The MJCF is generated from the kinematics (:class:`~shoulder_opt.geometry.ShoulderGeometry`
through :class:`~shoulder_opt.kinematics.HydraulicShoulder`) and the mass properties of
:class:`~shoulder_opt.dynamics.PlatformDynamics` (platform plus optional payload, lumped into one
inertial at their common centre of mass, so MuJoCo and ``PlatformDynamics.torque`` use the same
numbers):

* the world body holds the base points ``a_i`` (sites ``a0..a3``, in {A});
* body ``platform`` has its origin at the rotation centre C and a ``ball`` joint there (the
  passive spherical leg); its orientation is the platform rotation ``R`` (qpos = quaternion of R);
  sites ``c0..c3`` are the moving points ``m_i`` in {B};
* leg i is the spatial tendon ``leg<i>`` from ``a<i>`` to ``c<i>`` (its length is ``l_i``), driven
  by a ``motor`` actuator on the tendon, gear 1: ``ctrl[i]`` is the leg force ``f_i`` [N] (push
  positive: a positive tendon-actuator force acts along ``d l_i / d q``, i.e. extends the leg);
* the stroke end stops ``stroke_min <= l_i <= stroke_max`` are tendon limits (MuJoCo's soft
  constraint, ``solreflimit``);
* an inactive tendon equality per leg (``lock<i>``) locks a leg at a given length (a stuck leg).

Frames: MuJoCo's ball-joint velocity ``qvel`` is the angular velocity in the BODY frame; this
module converts: ``omega = R qvel`` (base frame, the library's convention), tendon moments
``d l / d qvel = J R``, generalised forces ``qfrc = R^T J^T f``.

``mujoco`` is optional (``pip install "shoulder_opt[physics]"``); it is imported on first use.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from shoulder_opt import so3
from shoulder_opt._validation import as_finite_scalar, as_integer, as_vector, require_type
from shoulder_opt.dynamics import STANDARD_GRAVITY, PlatformDynamics
from shoulder_opt.errors import InputError, PhysicsUnavailableError
from shoulder_opt.kinematics import HydraulicShoulder

__all__ = ["MOUNTS", "MujocoOptions", "MujocoShoulder", "import_mujoco", "mount_gravity", "shoulder_mjcf"]

#: mounting of the base plane: floor (gravity -z of {A}), wall (gravity -y), ceiling (gravity +z)
MOUNTS = ("floor", "wall", "ceiling")
INTEGRATORS = ("Euler", "implicitfast", "RK4")


def import_mujoco() -> Any:
    """The ``mujoco`` module, or :class:`PhysicsUnavailableError` naming the extra to install."""
    try:
        import mujoco
    except ImportError as exc:  # pragma: no cover - the test environment has it
        raise PhysicsUnavailableError(
            'the physical plant needs MuJoCo: pip install "shoulder_opt[physics]" (or pip install mujoco)'
        ) from exc
    return mujoco


def mount_gravity(mount: str, g: float = STANDARD_GRAVITY) -> np.ndarray:
    """Gravity vector in the base frame {A} for a ``mount`` of :data:`MOUNTS`. Shape (3,) [m/s^2].

    floor: ``(0, 0, -g)`` (platform above the base plane); wall: ``(0, -g, 0)`` (base plane
    vertical, gravity along -y0, as in :class:`~shoulder_opt.dynamics.PlatformDynamics`' example);
    ceiling: ``(0, 0, +g)`` (the platform hangs below the base).
    """
    if mount not in MOUNTS:
        raise InputError(f"mount must be one of {MOUNTS}, got {mount!r}")
    g = as_finite_scalar(g, "g", "m/s^2")
    return {"floor": np.array([0.0, 0.0, -g]), "wall": np.array([0.0, -g, 0.0]), "ceiling": np.array([0.0, 0.0, g])}[
        mount
    ]


@dataclass(frozen=True)
class MujocoOptions:
    """Simulation options of the MuJoCo model.

    Attributes:
        timestep: physics step [s] (default 2.5e-4: four steps per 1 kHz control sample; the
            hydraulic stiffness of the default cylinders gives platform modes near 200-300 Hz).
        joint_damping: viscous damping of the ball joint [N m s/rad] (>= 0, default 0).
        joint_friction: Coulomb friction torque of the ball joint [N m] (>= 0, default 0;
            MuJoCo's ``frictionloss``).
        integrator: ``"Euler"`` (semi-implicit, default), ``"implicitfast"`` or ``"RK4"`` (MuJoCo's names).
        stroke_stops: model the stroke end stops as tendon limits (default True).
    """

    timestep: float = 2.5e-4
    joint_damping: float = 0.0
    joint_friction: float = 0.0
    integrator: str = "Euler"
    stroke_stops: bool = True

    def __post_init__(self) -> None:
        ts = as_finite_scalar(self.timestep, "MujocoOptions.timestep", "s")
        if not 0 < ts <= 0.01:
            raise InputError(f"MujocoOptions.timestep must lie in (0, 0.01] [s], got {ts}")
        for name, unit in (("joint_damping", "N m s/rad"), ("joint_friction", "N m")):
            v = as_finite_scalar(getattr(self, name), f"MujocoOptions.{name}", unit)
            if v < 0:
                raise InputError(f"MujocoOptions.{name} must be >= 0 [{unit}], got {v}")
            object.__setattr__(self, name, v)
        if self.integrator not in INTEGRATORS:
            raise InputError(f"MujocoOptions.integrator must be one of {INTEGRATORS}, got {self.integrator!r}")
        object.__setattr__(self, "timestep", ts)
        if not isinstance(self.stroke_stops, (bool, np.bool_)):
            raise InputError(f"MujocoOptions.stroke_stops must be True or False, got {self.stroke_stops!r}")
        object.__setattr__(self, "stroke_stops", bool(self.stroke_stops))


def _vec(v: ArrayLike) -> str:
    return " ".join(f"{float(x):.17g}" for x in np.asarray(v, dtype=float).ravel())


def shoulder_mjcf(robot: HydraulicShoulder, dynamics: PlatformDynamics, options: MujocoOptions | None = None) -> str:
    """The MJCF text of the shoulder (see the module docstring).

    Args:
        robot: geometry (base and moving points, stroke).
        dynamics: mass properties (platform + payload, lumped) and the gravity vector.
        options: :class:`MujocoOptions` (default ``MujocoOptions()``).
    Raises:
        InputError: wrong types or a moving part without mass.
    """
    require_type(robot, HydraulicShoulder, "robot")
    require_type(dynamics, PlatformDynamics, "dynamics")
    opt = MujocoOptions() if options is None else options
    require_type(opt, MujocoOptions, "options")
    m = dynamics.mass
    if not m > 0:
        raise InputError(f"the moving part needs a positive mass for MuJoCo [kg], got {m}")
    com = dynamics.first_moment / m
    I_c = dynamics.inertia_body - m * (com @ com * np.eye(3) - np.outer(com, com))  # about the com, in {B}
    full = (I_c[0, 0], I_c[1, 1], I_c[2, 2], I_c[0, 1], I_c[0, 2], I_c[1, 2])
    g = robot.geometry
    a, c = robot.base_points, robot.moving_points
    lines = [
        '<mujoco model="hydraulic_shoulder">',
        '  <compiler angle="radian" inertiafromgeom="false" balanceinertia="false"/>',
        f'  <option timestep="{opt.timestep:.17g}" gravity="{_vec(dynamics.gravity)}" integrator="{opt.integrator}">',
        '    <flag contact="disable"/>',
        "  </option>",
        "  <worldbody>",
    ]
    lines += [f'    <site name="a{i}" pos="{_vec(a[i])}" size="0.005"/>' for i in range(4)]
    lines += [
        '    <body name="platform" pos="0 0 0">',
        f'      <joint name="ball" type="ball" pos="0 0 0" damping="{opt.joint_damping:.17g}" '
        f'frictionloss="{opt.joint_friction:.17g}"/>',
        f'      <inertial pos="{_vec(com)}" mass="{m:.17g}" fullinertia="{_vec(full)}"/>',
    ]
    lines += [f'      <site name="c{i}" pos="{_vec(c[i])}" size="0.005"/>' for i in range(4)]
    lines += ["    </body>", "  </worldbody>", "  <tendon>"]
    for i in range(4):
        rng = f'range="{g.stroke_min:.17g} {g.stroke_max:.17g}"'
        lim = f' limited="true" {rng}' if opt.stroke_stops else ' limited="false"'
        lines.append(f'    <spatial name="leg{i}"{lim}><site site="a{i}"/><site site="c{i}"/></spatial>')
    lines += ["  </tendon>", "  <actuator>"]
    lines += [f'    <motor name="f{i}" tendon="leg{i}" gear="1" ctrllimited="false"/>' for i in range(4)]
    lines += ["  </actuator>", "  <equality>"]
    lines += [f'    <tendon name="lock{i}" tendon1="leg{i}" active="false" solref="0.001 1"/>' for i in range(4)]
    lines += ["  </equality>", "</mujoco>"]
    return "\n".join(lines) + "\n"


class MujocoShoulder:
    """The shoulder as a MuJoCo model and data, read and written in the library's conventions.

    Args:
        robot: :class:`~shoulder_opt.kinematics.HydraulicShoulder`.
        dynamics: :class:`~shoulder_opt.dynamics.PlatformDynamics` (mass properties, gravity).
        options: :class:`MujocoOptions`.

    The platform starts at rest at ``R = I``; :meth:`set_state` puts it elsewhere.

    Attributes:
        model, data: the ``mujoco.MjModel`` / ``mujoco.MjData`` (public: for viewers and studies).
        timestep: physics step [s].
    """

    def __init__(
        self,
        robot: HydraulicShoulder,
        dynamics: PlatformDynamics,
        options: MujocoOptions | None = None,
    ) -> None:
        mujoco = import_mujoco()
        self._mj = mujoco
        self.robot, self.dynamics = robot, dynamics
        self.options = MujocoOptions() if options is None else options
        self.xml = shoulder_mjcf(robot, dynamics, self.options)
        self.model = mujoco.MjModel.from_xml_string(self.xml)
        self.data = mujoco.MjData(self.model)
        self.timestep = float(self.model.opt.timestep)
        self._two_stage = self.options.integrator != "RK4"  # mj_step1 / mj_step2 (see step)
        self._quat = np.empty(4)
        self._R = np.empty(9)
        self.set_state(np.zeros(3), np.zeros(3))

    # ------------------------------------------------------------------ state
    def set_state(self, angles: ArrayLike, omega: ArrayLike) -> None:
        """Set the pose (ZYX angles (3,) [rad]) and the base-frame angular velocity (3,) [rad/s]; forces zero."""
        q = as_vector(angles, 3, "angles", "rad")
        w = as_vector(omega, 3, "omega", "rad/s")
        R = so3.rotation_from_angles(q)
        self._mj.mju_mat2Quat(self._quat, np.ascontiguousarray(R).ravel())
        d = self.data
        d.qpos[:] = self._quat
        d.qvel[:] = R.T @ w
        d.ctrl[:] = 0.0
        d.qacc_warmstart[:] = 0.0
        self._mj.mj_forward(self.model, d)

    @property
    def rotation(self) -> np.ndarray:
        """Platform rotation ``R`` (3, 3) (from the ball joint's quaternion)."""
        self._mj.mju_quat2Mat(self._R, self.data.qpos)
        return self._R.reshape(3, 3).copy()

    @property
    def angles(self) -> np.ndarray:
        """ZYX angles of the platform. Shape (3,) [rad]."""
        return so3.vectors_batch(self.rotation[None])[0]

    @property
    def omega(self) -> np.ndarray:
        """Angular velocity in the base frame, ``R qvel``. Shape (3,) [rad/s]."""
        return self.rotation @ self.data.qvel

    @property
    def angular_acceleration(self) -> np.ndarray:
        """``d omega / dt`` in the base frame, ``R qacc`` (after :meth:`forward` or a step). Shape (3,) [rad/s^2]."""
        return self.rotation @ self.data.qacc

    @property
    def lengths(self) -> np.ndarray:
        """Leg (tendon) lengths ``l_i``. Shape (4,) [m]."""
        return self.data.ten_length.copy()

    @property
    def leg_rates(self) -> np.ndarray:
        """Leg rates ``ldot_i``. Shape (4,) [m/s]."""
        return self.data.ten_velocity.copy()

    def jacobian(self) -> np.ndarray:
        """``J`` with ``ldot = J omega`` (omega in {A}) from MuJoCo's tendon moments. Shape (4, 3) [m/rad]."""
        moments = np.asarray(self.data.ten_J, dtype=float).reshape(4, 3)  # d l / d qvel (body-frame omega)
        return moments @ self.rotation.T

    def actuator_torque(self) -> np.ndarray:
        """Torque of the actuator forces about C in {A}, ``R qfrc_actuator`` (= ``J^T f``). Shape (3,) [N m]."""
        return self.rotation @ self.data.qfrc_actuator

    # ------------------------------------------------------------------ input
    def set_leg_forces(self, forces: ArrayLike) -> None:
        """Leg forces for the next steps, push positive. Shape (4,) [N] (not validated: the caller's loop)."""
        self.data.ctrl[:] = forces

    def forward(self) -> None:
        """``mj_forward``: positions, velocities, forces and ``qacc`` for the current state and ``ctrl``."""
        self._mj.mj_forward(self.model, self.data)

    def step(self) -> None:
        """One physics step of :attr:`timestep` [s], after which every derived quantity (tendon
        lengths, rates and moments, ``J``) is that of the new state, as after :meth:`set_state`.

        ``mj_step`` leaves them at the state it started from: read after it, the leg rates were
        one step old, and the chambers of a closed valve, integrated with them, gained energy (the
        rates that moved the platform are the new ones, semi-implicit Euler). So: ``mj_step2`` (the
        integration; ``mj_step1`` ran at the end of the previous step or in :meth:`set_state`), then
        ``mj_step1`` at the new state; with RK4 (which ``mj_step2`` does not do) ``mj_step`` then
        ``mj_forward``."""
        if self._two_stage:
            self._mj.mj_step2(self.model, self.data)
            self._mj.mj_step1(self.model, self.data)
        else:
            self._mj.mj_step(self.model, self.data)
            self._mj.mj_forward(self.model, self.data)

    def lock_leg(self, leg: int, length: float | None = None) -> None:
        """Lock leg ``leg`` (0..3) at ``length`` [m] (default: its current length): a stuck leg
        (MuJoCo tendon equality ``l_i = length``)."""
        leg = as_integer(leg, "leg", 0, 3)
        L = float(self.data.ten_length[leg]) if length is None else as_finite_scalar(length, "length", "m")
        # the equality is  l - l(qpos0) = polycoef[0]  for a single tendon
        self.model.eq_data[leg, 0] = L - float(self.model.tendon_length0[leg])
        self.model.eq_data[leg, 1:5] = 0.0
        self.data.eq_active[leg] = 1
        self._mj.mj_forward(self.model, self.data)  # the constraint rows of the next step include it

    def unlock_leg(self, leg: int) -> None:
        """Release leg ``leg`` (0..3), locked by :meth:`lock_leg`."""
        self.data.eq_active[as_integer(leg, "leg", 0, 3)] = 0
        self._mj.mj_forward(self.model, self.data)

    def constraint_force(self) -> np.ndarray:
        """Torque of the constraints (stroke stops, locks, joint friction) about C in {A}. Shape (3,) [N m]."""
        return self.rotation @ self.data.qfrc_constraint

    def energy(self) -> tuple[float, float]:
        """``(potential, kinetic)`` energy of the platform [J] (MuJoCo's ``mj_energyPos/Vel``;
        potential relative to C)."""
        self._mj.mj_energyPos(self.model, self.data)
        self._mj.mj_energyVel(self.model, self.data)
        return float(self.data.energy[0]), float(self.data.energy[1])

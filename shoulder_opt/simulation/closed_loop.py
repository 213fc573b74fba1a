"""Closed-loop simulation: plant, noisy length sensors, estimator, MPC, force allocation.

Each sample ``k`` (time ``t = k dt``):

1. measure the four lengths of the true plant, plus Gaussian noise ``N(0, noise^2)`` [m], and the
   sensor fault (:class:`SensorFault`) if one is injected;
2. estimate the pose (``OrientationEstimator`` (``"lsq"``) or ``OrientationFilter``
   (``"filter"``), given the angular velocity commanded over the last sample as their motion
   prior; or the closed-form forward kinematics, branch nearest the previous estimate; or the true
   pose with ``estimator="truth"``);
3. run the MPC on the estimate and the reference ``trajectory.horizon(t, dt, N)``;
4. allocate leg forces for the torque ``PlatformDynamics.torque(angles, omega, alpha)`` with
   ``alpha = (omega_k - omega_{k-1}) / dt``;
5. advance the plant by ``dt`` with the commanded leg rates.

Components are optional: pass objects, ``"auto"`` (the package's defaults) or None.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from shoulder_opt import so3
from shoulder_opt._validation import as_finite_scalar, as_integer, as_vector, read_only, real_array
from shoulder_opt.allocation import AllocationSpec, ForceAllocator
from shoulder_opt.dynamics import PlatformDynamics
from shoulder_opt.errors import ControlError, KinematicsError, ShoulderOptError
from shoulder_opt.estimation import FILTER_PRESETS, EstimatorSettings, OrientationEstimator, OrientationFilter
from shoulder_opt.kinematics import HydraulicShoulder, legs
from shoulder_opt.mpc import NonlinearMPC, TrackingMPC
from shoulder_opt.mpc.result import invalid_input_step
from shoulder_opt.simulation.plant import FAILURE_MODES, ShoulderPlant
from shoulder_opt.simulation.result import SimulationResult
from shoulder_opt.trajectories import Trajectory

__all__ = [
    "SENSOR_FAULTS",
    "ClosedFormEstimate",
    "ClosedFormEstimator",
    "ClosedLoopSimulation",
    "LegFailure",
    "SensorFault",
]


@dataclass(frozen=True)
class ClosedFormEstimate:
    """Output of :meth:`ClosedFormEstimator.update`: ``angles`` (3,) [rad] (read-only),
    ``method`` (``"gauss_newton"``, ``"closed_form"`` or ``"hold"``), ``residual`` [m] (largest
    length residual; NaN for ``"hold"``)."""

    angles: np.ndarray
    method: str
    residual: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "angles", read_only(self.angles))


class ClosedFormEstimator:
    """Light pose estimator for controller studies (no noise model, no fault detection).

    Gauss-Newton on the four lengths from the previous estimate (``R <- exp(d) R`` with
    ``d = lstsq(J, l_meas - l(R))``, up to ``iterations`` steps), started from the closed-form
    FK (branch nearest ``initial``) at the first call or when Gauss-Newton does not converge.
    (The closed form alone may pick the wrong sign branch of ``cos(theta_3)`` where the two merge.)
    A missing reading (NaN, a dropout; or an infinite one) is left out: three legs still determine the pose away from
    their singular face (the residual is then 0: nothing checks it); with fewer than three, or when
    the three-leg solve does not converge, the estimate is held (``"hold"``).

    Args:
        robot: HydraulicShoulder. initial: ZYX angles (3,) [rad] to start from (None: closed form).
        iterations: Gauss-Newton steps per update.
    """

    def __init__(self, robot: HydraulicShoulder, initial: object = None, iterations: int = 3) -> None:
        if not isinstance(robot, HydraulicShoulder):
            raise ControlError(f"robot must be a HydraulicShoulder, got {type(robot).__name__}")
        if isinstance(iterations, bool) or not isinstance(iterations, int) or iterations < 1:
            raise ControlError(f"iterations must be a positive integer, got {iterations!r}")
        self.robot = robot
        robot.warm_up()  # the closed-form kernels are loaded now, not in the first sample
        self._moving = np.array(robot.moving_points, dtype=np.float64)
        self._base = np.array(robot.base_points, dtype=np.float64)
        self._last = None if initial is None else as_vector(initial, 3, "initial", "rad", ControlError).copy()
        self._R: np.ndarray | None = None
        self.iterations = iterations
        eye = np.eye(3)[None]  # compile / load the kernels with the types of `update`
        legs.jacobian_batch(eye, self._moving, self._base)
        legs.lengths_batch(eye, self._moving, self._base)
        so3.rotations_batch(np.zeros((1, 3)), so3.ROTATION_VECTOR)

    def _closed_form(self, lengths: np.ndarray) -> np.ndarray | None:
        try:
            fk = self.robot.forward_kinematics(lengths, tol=1e-2)
        except KinematicsError:
            return None
        c = np.asarray(fk.candidates, dtype=np.float64)
        ref = np.zeros(3) if self._last is None else self._last
        return np.ascontiguousarray(c[int(np.argmin(np.linalg.norm(c - ref, axis=1)))])

    def update(self, lengths: object) -> ClosedFormEstimate:
        """Estimate from the four measured lengths (4,) [m]."""
        lm = real_array(lengths, "lengths", "(4,)", "m", ControlError)
        if lm.shape != (4,):
            raise ControlError(f"lengths must have shape (4,) [m], got shape {lm.shape}")
        method = "gauss_newton"
        read = np.isfinite(lm)  # a NaN (dropout) or an infinite reading is left out
        held = self._last if self._last is not None else np.zeros(3)
        if read.sum() < 3:
            return ClosedFormEstimate(held, "hold", math.nan)
        if self._R is None:
            a = self._closed_form(lm) if self._last is None else self._last
            if a is None:
                return ClosedFormEstimate(np.zeros(3), "hold", math.nan)
            self._R = so3.rotations_batch(a[None])[0]
        R = self._R
        m, b = self._moving, self._base
        for _ in range(self.iterations):
            lengths_R, J = legs.jacobian_batch(R[None], m, b)
            d = np.linalg.lstsq(J[0][read], (lm - lengths_R[0])[read], rcond=None)[0]
            if not np.all(np.isfinite(d)):
                break
            R = so3.rotations_batch(np.ascontiguousarray(d[None]), so3.ROTATION_VECTOR)[0] @ R
            if np.linalg.norm(d) < 1e-10:
                break
        res = float(np.max(np.abs(lm - legs.lengths_batch(R[None], m, b)[0])[read]))
        if not np.isfinite(res) or res > 1e-2:
            a = self._closed_form(lm) if read.all() else None
            if a is None:
                return ClosedFormEstimate(self._last if self._last is not None else np.zeros(3), "hold", math.nan)
            R = so3.rotations_batch(a[None])[0]
            method = "closed_form"
        self._R = R
        self._last = so3.vectors_batch(R[None])[0]
        return ClosedFormEstimate(self._last, method, res)


def _auto_estimator(robot: HydraulicShoulder, noise: float) -> OrientationEstimator:
    return OrientationEstimator(robot, EstimatorSettings(sigma=max(noise, 1e-5)))


#: the sensor fault classes :class:`SensorFault` injects
SENSOR_FAULTS = ("bias", "drift", "stuck", "spikes", "dropout")


@dataclass(frozen=True)
class SensorFault:
    """A fault of the length sensor of leg ``leg`` (0..3) from ``time`` [s] for ``duration`` [s]
    (None: to the end). ``kind`` and ``size``:

    - ``"bias"``: the reading is offset by ``size`` [m];
    - ``"drift"``: offset by ``size * (t - time)``, ``size`` a rate [m/s];
    - ``"stuck"``: the reading freezes at its value at ``time`` (``size`` unused);
    - ``"spikes"``: with probability ``spike_probability`` per sample the reading jumps by
      ``+-size`` [m] for that sample (signs random, from ``seed``);
    - ``"dropout"``: the reading is NaN (``size`` unused).
    """

    kind: str
    leg: int
    size: float = 0.005
    time: float = 1.0
    duration: float | None = None
    spike_probability: float = 0.05
    seed: int = 0

    def __post_init__(self) -> None:
        if self.kind not in SENSOR_FAULTS:
            raise ControlError(f"SensorFault.kind must be one of {SENSOR_FAULTS}, got {self.kind!r}")
        as_integer(self.leg, "SensorFault.leg", 0, 3, error=ControlError)
        for name, unit in (("size", "m or m/s"), ("time", "s"), ("spike_probability", "1")):
            as_finite_scalar(getattr(self, name), f"SensorFault.{name}", unit, ControlError)
        if self.time < 0:
            raise ControlError(f"SensorFault.time must be >= 0 [s], got {self.time}")
        if (
            self.duration is not None
            and not as_finite_scalar(self.duration, "SensorFault.duration", "s", ControlError) > 0
        ):
            raise ControlError(f"SensorFault.duration must be positive [s] or None, got {self.duration}")
        if not 0.0 < self.spike_probability <= 1.0:
            raise ControlError(f"SensorFault.spike_probability must lie in (0, 1], got {self.spike_probability}")

    def active(self, t: float) -> bool:
        """Whether the fault acts at time ``t`` [s]."""
        return t >= self.time - 1e-12 and (self.duration is None or t < self.time + self.duration - 1e-12)

    def corrupt(self, times: object, readings: object) -> np.ndarray:
        """The faulty readings (K, 4) [m] for clean ``readings`` (K, 4) [m] at ``times`` (K,) [s]."""
        t = np.asarray(times, dtype=float).reshape(-1)
        out = np.array(readings, dtype=float).reshape(len(t), 4)
        sensor = FaultySensor(self)
        for k in range(len(t)):
            out[k] = sensor.read(float(t[k]), out[k])
        return out


class FaultySensor:
    """The per-sample state of a :class:`SensorFault` (the frozen value, the spike generator)."""

    def __init__(self, fault: SensorFault) -> None:
        self.fault = fault
        self._rng = np.random.default_rng(fault.seed)
        self._frozen: float | None = None

    def read(self, t: float, reading: np.ndarray) -> np.ndarray:
        """The reading (4,) [m] of the sensors at time ``t`` [s] for the clean ``reading`` (4,)."""
        f = self.fault
        if not f.active(t):
            return reading
        out = np.array(reading, dtype=float)
        i = f.leg
        if f.kind == "bias":
            out[i] += f.size
        elif f.kind == "drift":
            out[i] += f.size * (t - f.time)
        elif f.kind == "stuck":
            if self._frozen is None:
                self._frozen = float(out[i])
            out[i] = self._frozen
        elif f.kind == "spikes":
            if self._rng.random() < f.spike_probability:
                out[i] += f.size * (1.0 if self._rng.random() < 0.5 else -1.0)
        else:
            out[i] = math.nan
        return out


def _auto_filter(robot: HydraulicShoulder, noise: float, dt: float) -> OrientationFilter:
    """The SO(3) filter with the preset of the sample rate nearest ``1 / dt`` (on a log scale), at ``dt``."""
    rate = min(FILTER_PRESETS, key=lambda r: abs(math.log(r * dt)))
    return OrientationFilter(robot, FILTER_PRESETS[rate].replace(sigma=max(noise, 1e-5), dt=dt))


def _auto_allocation(robot: HydraulicShoulder) -> tuple[ForceAllocator, PlatformDynamics, str]:
    """``(ForceAllocator, PlatformDynamics, note)`` for the default run: preload objective (every
    actuator keeps pushing with the default preload), the exact null-space path, the default
    hydraulic cylinders, and the illustrative platform of :mod:`shoulder_opt.dynamics`.
    (The one place where the simulation builds an allocator.)"""
    return ForceAllocator(robot, spec=AllocationSpec(objective="preload"), solver="nullspace"), PlatformDynamics(), ""


def without_leg(allocator: ForceAllocator, leg: int) -> ForceAllocator:
    """A new allocator of the same problem and solver with leg ``leg`` (0..3) removed (zero force),
    the legs it already had removed kept. Raises AllocationError when no leg would be left."""
    spec = allocator.spec
    failed = {**dict(spec.failed), leg: None}
    spec, settings = replace(spec, failed=failed), allocator.solver_settings or None
    return ForceAllocator(allocator.robot, spec, solver=allocator.solver, solver_settings=settings)


@dataclass(frozen=True)
class LegFailure:
    """Leg ``leg`` (0..3) fails in ``mode`` ('limp' or 'stuck') at ``time`` [s]; the controller
    is told ``detection_delay`` [s] later (None: never told)."""

    leg: int
    mode: str
    time: float
    detection_delay: float | None = 0.0

    def __post_init__(self) -> None:
        as_integer(self.leg, "LegFailure.leg", 0, 3, error=ControlError)
        if self.mode not in FAILURE_MODES:
            raise ControlError(f"LegFailure.mode must be one of {FAILURE_MODES}, got {self.mode!r}")
        if not as_finite_scalar(self.time, "LegFailure.time", "s", ControlError) >= 0:
            raise ControlError(f"LegFailure.time must be finite and >= 0 [s], got {self.time}")
        delay = self.detection_delay
        if delay is not None and not as_finite_scalar(delay, "LegFailure.detection_delay", "s", ControlError) >= 0:
            raise ControlError(f"LegFailure.detection_delay must be >= 0 [s] or None, got {self.detection_delay}")


class EstimatorRecord:
    """What the simulation records of the estimator's output per sample (when it has it):
    ``status``, ``faulty_leg``, ``fault`` and ``innovations`` (4,) [m]."""

    def __init__(self, K: int) -> None:
        self.status: list[str] = [""] * K
        self.fault: list[str] = [""] * K
        self.leg = np.full(K, -1, dtype=np.int64)
        self.innovations = np.full((K, 4), np.nan)
        self.any_innovations = False

    def record(self, k: int, out: Any) -> None:
        """Store sample k of an estimator output (None: nothing)."""
        if out is None:
            return
        st = getattr(out, "status", None)
        self.status[k] = "" if st is None else str(st)
        fault = getattr(out, "fault", None)
        self.fault[k] = "" if fault is None else str(fault)
        leg = getattr(out, "faulty_leg", None)
        self.leg[k] = -1 if leg is None else int(leg)
        y = getattr(out, "innovations", None)
        if y is not None:
            self.innovations[k] = y
            self.any_innovations = True

    def fields(self) -> dict[str, Any]:
        """The :class:`SimulationResult` fields."""
        return {
            "estimator_status": tuple(self.status),
            "estimator_fault": tuple(self.fault),
            "estimator_faulty_leg": self.leg,
            "innovations": self.innovations if self.any_innovations else None,
        }


#: most samples one :meth:`ClosedLoopSimulation.run` simulates (its records are allocated up front)
MAX_SAMPLES = 10_000_000


class ClosedLoopSimulation:
    """Run a controller against the kinematic plant along a reference trajectory.

    Args:
        robot: HydraulicShoulder. trajectory: a :class:`~shoulder_opt.trajectories.Trajectory`.
        controller: ``TrackingMPC`` or ``NonlinearMPC`` (anything with ``horizon``, ``dt``,
            ``step(angles, reference)`` and ``set_leg_failure``).
        noise: standard deviation of the length sensors [m].
        estimator: object with ``update(lengths) -> .angles``, ``"auto"``, ``"closed_form"`` or
            ``"truth"`` (perfect pose, for controller-only studies).
        allocator, dynamics: ``ForceAllocator`` / ``PlatformDynamics`` objects, ``"auto"`` or None.
        actuator_lag: per-leg first-order time constant [s] of the plant, or None.
        failure: a :class:`LegFailure` or None. initial_angles: plant start (default the
            reference at t = 0) [rad]. seed: noise generator seed.
    """

    def __init__(
        self,
        robot: HydraulicShoulder,
        trajectory: Trajectory,
        controller: TrackingMPC | NonlinearMPC,
        noise: float = 0.0,
        estimator: Any = "auto",
        allocator: Any = "auto",
        dynamics: Any = "auto",
        actuator_lag: float | None = None,
        failure: LegFailure | None = None,
        initial_angles: object = None,
        seed: int = 0,
        sensor_fault: SensorFault | None = None,
    ) -> None:
        for what, obj, methods in (("trajectory", trajectory, ("angles",)), ("controller", controller, ("step",))):
            missing = [m for m in methods if not callable(getattr(obj, m, None))]
            if missing:
                raise ControlError(f"{what} must have {', '.join(missing)}(), got {type(obj).__name__}")
        self.robot, self.trajectory, self.controller = robot, trajectory, controller
        noise = as_finite_scalar(noise, "noise", "m", ControlError)
        if not (noise >= 0 and math.isfinite(noise)):
            raise ControlError(f"noise must be a finite standard deviation >= 0 [m], got {noise}")
        self.noise = noise
        q0 = trajectory.angles(0.0) if initial_angles is None else np.asarray(initial_angles, dtype=float)
        self.plant = ShoulderPlant(robot, q0, actuator_lag=actuator_lag)
        if isinstance(estimator, str):
            if estimator in ("auto", "lsq"):
                estimator = _auto_estimator(robot, noise)
            elif estimator == "filter":
                estimator = _auto_filter(robot, noise, controller.dt)
            elif estimator == "closed_form":
                estimator = ClosedFormEstimator(robot, q0)
            elif estimator != "truth":
                raise ControlError(
                    f"estimator must be an object, 'auto', 'lsq', 'filter', 'closed_form' or 'truth', got {estimator!r}"
                )
        elif not callable(getattr(estimator, "update", None)):
            raise ControlError(
                "estimator must be an object with update(lengths), 'auto', 'lsq', 'filter', 'closed_form' or "
                f"'truth', got {type(estimator).__name__}"
            )
        self.estimator = estimator
        # the estimator's motion prior: the angular velocity commanded over the last sample
        self._motion_prior = isinstance(estimator, OrientationEstimator)
        self._filter = isinstance(estimator, OrientationFilter)
        if sensor_fault is not None and not isinstance(sensor_fault, SensorFault):
            raise ControlError(f"sensor_fault must be a SensorFault or None, got {type(sensor_fault).__name__}")
        self.sensor_fault = sensor_fault
        self.allocation_note = ""
        if allocator == "auto" or dynamics == "auto":
            a, d, self.allocation_note = _auto_allocation(robot)
            allocator = a if allocator == "auto" else allocator
            dynamics = d if dynamics == "auto" else dynamics
        if (allocator is None) != (dynamics is None):
            raise ControlError("allocator and dynamics must be given together (or both None)")
        self.allocator, self.dynamics = allocator, dynamics
        if failure is not None and not isinstance(failure, LegFailure):
            raise ControlError(f"failure must be a LegFailure or None, got {type(failure).__name__}")
        self.failure = failure
        self._ran = False
        try:
            self.rng = np.random.default_rng(seed)
        except (TypeError, ValueError) as exc:
            raise ControlError(f"seed must be a non-negative integer, got {seed!r}") from exc

    def run(self, duration: float) -> SimulationResult:
        """Simulate ``duration`` [s] (``floor(duration / dt)`` samples, at least one) from t = 0. Once per
        simulation: the plant, the controller, the estimator and the noise generator keep the state
        a run leaves (a second call raises ControlError; build a new simulation)."""
        if self._ran:
            raise ControlError(
                "this ClosedLoopSimulation has run: its plant, controller, estimator and noise keep the state "
                "the run left; build a new one (with new controller and estimator objects) for another run"
            )
        duration = as_finite_scalar(duration, "duration", "s", ControlError)
        if not (duration > 0 and math.isfinite(duration)):
            raise ControlError(f"duration must be positive and finite [s], got {duration}")
        c, plant, dt, N = self.controller, self.plant, self.controller.dt, self.controller.horizon
        if not duration / dt <= MAX_SAMPLES:
            raise ControlError(f"duration / dt must be at most {MAX_SAMPLES:g} samples, got {duration} s / {dt} s")
        self._ran = True
        K = math.floor(duration / dt + 1e-9)  # as the physical loop: every sample starts before the end
        if K < 1:
            raise ControlError(f"duration must be at least one sample ({dt:g} s), got {duration:g} s")
        rec = {
            k: np.full((K, w), np.nan)
            for k, w in (
                ("angles", 3),
                ("estimate", 3),
                ("reference", 3),
                ("lengths", 4),
                ("measured", 4),
                ("rates_cmd", 4),
                ("rates", 4),
                ("omega", 3),
                ("forces", 4),
            )
        }
        times = np.arange(K) * dt
        t_est, t_mpc, t_alloc = np.zeros(K), np.zeros(K), np.zeros(K)
        status, iters, alloc_status, step_solvers = [], np.zeros(K, dtype=int), [], []
        clipped = np.zeros(K, dtype=bool)
        omega_prev, forces_prev = np.zeros(3), None
        told = failed = False
        allocator = self.allocator  # this run's (a failure replaces it)
        sensor = None if self.sensor_fault is None else FaultySensor(self.sensor_fault)
        diag = EstimatorRecord(K)
        f = self.failure
        for k in range(K):
            t = times[k]
            if f is not None and not failed and t >= f.time - 1e-12:
                plant.fail_leg(f.leg, f.mode)
                failed = True
            if (
                f is not None
                and failed
                and not told
                and f.detection_delay is not None
                and t >= f.time + f.detection_delay - 1e-12
            ):
                c.set_leg_failure(f.leg, f.mode)
                told = True
                if isinstance(allocator, ForceAllocator) and self.dynamics is not None:
                    # the allocator too: a limp leg carries no force, a locked one no controlled force
                    # (its forces were allocated over four legs until the end of the run)
                    try:
                        allocator = without_leg(allocator, f.leg)
                    except ShoulderOptError as exc:
                        self.allocation_note = f"allocation unavailable: {type(exc).__name__}: {exc}"
                        self.allocator = self.dynamics = allocator = None
            true_l = plant.lengths
            meas = true_l + (self.rng.normal(0.0, self.noise, 4) if self.noise > 0 else 0.0)
            if sensor is not None:
                meas = sensor.read(t, meas)
            t0 = time.perf_counter()
            if self.estimator == "truth":
                out: Any = None
                est = plant.angles
            else:
                if self._filter and k > 0:
                    out = self.estimator.update(meas, omega=omega_prev)
                elif self._motion_prior and k > 0:
                    out = self.estimator.update(meas, omega=omega_prev, dt=dt)
                else:
                    out = self.estimator.update(meas)
                est = np.asarray(out.angles, float)
            t1 = time.perf_counter()
            diag.record(k, out)
            ref = self.trajectory.horizon(t, dt, N)
            t2 = time.perf_counter()
            if np.all(np.isfinite(est)):
                s = c.step(est, ref)
            else:  # no pose (a filter whose first lengths disagree, a reading missing at the start): stand still
                c.reset()  # the command the MPC remembers is not the one the plant gets
                s = replace(invalid_input_step(N, 0.0), message="no pose estimate this sample: zero command")
            t3 = time.perf_counter()
            if allocator is not None and not np.all(np.isfinite(est)):
                alloc_status.append("no_estimate")  # no pose to allocate at (the forces stay NaN)
            elif allocator is not None:
                try:
                    tau = self.dynamics.torque(est, s.omega, (s.omega - omega_prev) / dt)
                    res = allocator.solve(est, tau, previous=forces_prev)
                    f_k = np.asarray(res.forces, float).reshape(4)
                    alloc_status.append(res.status)
                    if np.all(np.isfinite(f_k)):
                        forces_prev = f_k
                    rec["forces"][k] = f_k
                except ShoulderOptError as exc:  # a user-supplied allocator or dynamics refused: record, go on
                    self.allocation_note = f"allocation unavailable: {type(exc).__name__}: {exc}"
                    self.allocator = self.dynamics = allocator = None
                    alloc_status.append("unavailable")
            t4 = time.perf_counter()
            t_est[k], t_mpc[k], t_alloc[k] = t1 - t0, t3 - t2, t4 - t3
            rec["angles"][k], rec["estimate"][k], rec["reference"][k] = plant.angles, est, ref[0]
            rec["lengths"][k], rec["measured"][k] = true_l, meas
            rec["rates_cmd"][k], rec["omega"][k] = s.leg_rates, s.omega
            status.append(s.status)
            step_solvers.append(s.solver)
            iters[k] = s.iterations
            clipped[k] = s.reference_clipped
            omega_prev = s.omega
            plant.advance(s.leg_rates, dt)
            rec["rates"][k] = plant.leg_rates_realised
        g = self.robot.geometry
        ref_c = np.clip(rec["reference"], -g.workspace_limit, g.workspace_limit)
        Rt = so3.rotations_batch(rec["angles"])
        err = so3.angles_between_batch(Rt, so3.rotations_batch(ref_c))
        lo, hi = c.settings.rate_limit_lo, c.settings.rate_limit_hi
        return SimulationResult(
            times=times,
            angles=rec["angles"],
            estimated_angles=rec["estimate"],
            reference=rec["reference"],
            tracking_error=err,
            lengths=rec["lengths"],
            measured_lengths=rec["measured"],
            commanded_leg_rates=rec["rates_cmd"],
            leg_rates=rec["rates"],
            omega=rec["omega"],
            forces=rec["forces"] if np.any(np.isfinite(rec["forces"])) else None,
            status=tuple(status),
            iterations=iters,
            reference_clipped=clipped,
            estimator_time=t_est,
            mpc_time=t_mpc,
            allocation_time=t_alloc,
            stroke=(g.stroke_min, g.stroke_max),
            leg_rate_bounds=(lo.copy(), hi.copy()),
            workspace_limit=g.workspace_limit,
            failure=self.failure,
            sensor_fault=self.sensor_fault,
            **diag.fields(),
            components={
                "controller": type(c).__name__,
                "solver": getattr(c, "solver_name", ""),
                "fallback_solver": getattr(c, "fallback_solver", None),
                "step_solvers": tuple(step_solvers),
                "estimator": "truth" if self.estimator == "truth" else type(self.estimator).__name__,
                "allocator": (
                    type(self.allocator).__name__ if self.allocator is not None else (self.allocation_note or "none")
                ),
                "allocation_status": tuple(alloc_status),
            },
        )

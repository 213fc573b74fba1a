"""``ForceAllocator``: actuator forces for a platform torque, every control sample."""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from shoulder_opt._validation import as_vector_or_batch, real_array
from shoulder_opt.actuators import N_LEGS, ForceBounds, HydraulicCylinder
from shoulder_opt.allocation import exact
from shoulder_opt.allocation.qp_path import QPAllocation
from shoulder_opt.allocation.result import (
    STATUSES,
    AllocationResult,
    AllocationStatus,
    BatchAllocationResult,
)
from shoulder_opt.allocation.spec import AllocationSpec, Objective
from shoulder_opt.errors import AllocationError
from shoulder_opt.kinematics.robot import HydraulicShoulder

SOLVER_EXACT = "nullspace"
_clock = time.perf_counter
_FLOAT64 = np.dtype(np.float64)
_NAN4 = np.full(N_LEGS, math.nan)
_NAN4.setflags(write=False)
_OUT, _OUT_ANGLES = exact.OUT_LEN, exact.OUT_LEN_ANGLES
_allocate_one, _allocate_one_at_angles = exact.allocate_one, exact.allocate_one_at_angles


def _array(value: Any, shape: tuple[int, ...], name: str, unit: str) -> np.ndarray:
    """float64 array of ``shape`` (finiteness is checked by the kernels); AllocationError otherwise.

    A float64 ndarray of the right shape is returned as it is, whatever its layout and writeability:
    the kernels are compiled for read-only arrays of any layout and never write into their inputs,
    so the one check that matters per control sample costs a type, a dtype and a shape comparison.
    """
    if type(value) is np.ndarray and value.dtype is _FLOAT64 and value.shape == shape:
        return value
    arr = real_array(value, name, shape, unit, AllocationError)
    if arr.shape != shape:
        raise AllocationError(f"{name} must have shape {shape} [{unit}], got shape {arr.shape}")
    return arr


def _batch(value: Any, width: int, name: str, unit: str) -> np.ndarray:
    """Finite float array of shape (N, width) (the shared check, with AllocationError)."""
    arr, single = as_vector_or_batch(value, width, name, unit, error=AllocationError)
    if single:
        raise AllocationError(f"{name} must have shape (N, {width}) [{unit}] for a batch, got shape ({width},)")
    return np.ascontiguousarray(arr)


def _result(out: np.ndarray, status: AllocationStatus, solver: str, t0: float, iterations: int) -> AllocationResult:
    """Freeze ``out`` (OUT_LEN or OUT_LEN_ANGLES entries, then two for the wall time since ``t0``
    and ``iterations``) into a result."""
    out[-1] = iterations
    out[-2] = _clock() - t0
    out.setflags(write=False)
    return AllocationResult(out, status, solver)


def _read_only_flags(flags: np.ndarray) -> np.ndarray:
    """``flags`` (a new boolean array) made read-only, as the result's other arrays."""
    flags.flags.writeable = False
    return flags


def _bad_input(**arrays: np.ndarray) -> AllocationError:
    """The error for a kernel's CODE_BAD_INPUT: names the first non-finite input."""
    units = {"angles": "rad", "J": "m/rad", "torque": "N m", "previous": "N"}
    for name, arr in arrays.items():
        if name == "previous":
            nan = np.isnan(arr)
            bad = np.isinf(arr) | (nan if 0 < nan.sum() < arr.size else False)
        else:
            bad = ~np.isfinite(arr)
        if np.any(bad):
            what = "must be finite, or all NaN (no previous forces)" if name == "previous" else "must be finite"
            return AllocationError(f"{name} {what} [{units[name]}], got {arr.tolist()}")
    return AllocationError("non-finite input")  # not reached: the kernels flag only what is checked above


def _checked(code: int, out: np.ndarray) -> int:
    """The code of the second kernel call (after the bounded least squares): a negative code there
    (nothing finite came out) is ``solver_failed`` with NaN forces, never an index into STATUSES."""
    if code >= 0 and np.all(np.isfinite(out[0:4])):
        return code
    out[0:4] = math.nan
    return AllocationStatus.SOLVER_FAILED.code


class ForceAllocator:
    """Distribute a platform torque over the four actuators (``tau = J^T f``).

    Args:
        robot: kinematic model (default :class:`~shoulder_opt.kinematics.HydraulicShoulder`).
        spec: the problem: objective, actuators, preload, weights, continuity, max_step, failed
            actuators, ... (:class:`~shoulder_opt.allocation.AllocationSpec`; default ``AllocationSpec()``:
            ``min_norm`` with the default hydraulic cylinders).
        solver: ``"nullspace"`` (the exact closed-form path, default) or a QP backend name of
            :mod:`shoulder_opt.qp` (needed for the spec's ``constraints`` / ``torque_weight``).
        solver_settings: QP path only: keyword settings for :func:`shoulder_opt.qp.make_solver`.

    The exact path's numba kernels are compiled when :mod:`shoulder_opt.allocation` is first
    imported (then loaded from the on-disk cache), and the constructor runs every path once
    (:meth:`warm_up`), so no control step compiles anything. ``solve`` never raises on finite
    input of the right shape; malformed input raises :class:`~shoulder_opt.errors.AllocationError`.
    """

    def __init__(
        self,
        robot: HydraulicShoulder | None = None,
        spec: AllocationSpec | None = None,
        solver: str = SOLVER_EXACT,
        solver_settings: Mapping[str, Any] | None = None,
    ) -> None:
        if robot is None:
            robot = HydraulicShoulder()
        if not isinstance(robot, HydraulicShoulder):
            raise AllocationError(f"robot must be a HydraulicShoulder, got {type(robot).__name__}")
        if spec is None:
            spec = AllocationSpec()
        if not isinstance(spec, AllocationSpec):
            raise AllocationError(f"spec must be an AllocationSpec, got {type(spec).__name__}")
        if not isinstance(solver, str):
            raise AllocationError(f"solver must be a string, got {solver!r}")
        if solver_settings is not None and not isinstance(solver_settings, Mapping):
            raise AllocationError(f"solver_settings must be a mapping of QP settings, got {solver_settings!r}")
        self._robot, self._spec, self._solver = robot, spec, solver
        self._settings = dict(solver_settings or {})
        self._m = np.ascontiguousarray(robot.moving_points)
        self._a = np.ascontiguousarray(robot.base_points)
        self._params = exact.parameters(spec)
        self._qp: QPAllocation | None = None
        if solver == SOLVER_EXACT:
            if spec.needs_qp or self._settings:
                raise AllocationError(
                    "constraints, torque_weight and solver_settings need a QP solver (solver='osqp', 'daqp', ...); "
                    "the exact 'nullspace' path handles bounds, preload, continuity, max_step and failed actuators"
                )
        else:
            self._qp = QPAllocation(spec, solver, self._settings, robot.jacobian(np.zeros(3)))
            self._solver = self._qp.solver  # the registry's name ("daqp" -> "qpsolvers:daqp")
        self.warm_up()

    def __copy__(self) -> ForceAllocator:
        """A copy is a deep copy (a QP-path allocator's solver handle refuses, with SolverError)."""
        return copy.deepcopy(self)

    def warm_up(self) -> None:
        """Run the exact path once (a feasible and an infeasible torque, single and batched), so that
        the first control step finds everything loaded."""
        q = np.zeros((1, 3))
        for tau in (np.zeros((1, 3)), np.full((1, 3), 1e9)):
            self._exact_one_at_angles(q[0], tau[0], _NAN4, _clock())
            if self._qp is None:
                self.solve_jacobian(self._robot.jacobian(q[0]), tau[0])
            self._exact_batch_at_angles(q, tau)

    def __reduce__(self):
        return (ForceAllocator, (self._robot, self._spec, self._solver, self._settings or None))

    def __repr__(self) -> str:
        s = self._spec
        return (
            f"ForceAllocator(objective={Objective(s.objective).value!r}, solver={self._solver!r}, preload={s.preload}, "
            f"failed={dict(s.failed)})"
        )

    # ----------------------------------------------------------------- read-only
    @property
    def robot(self) -> HydraulicShoulder:
        """The kinematic model."""
        return self._robot

    @property
    def spec(self) -> AllocationSpec:
        """The problem description."""
        return self._spec

    @property
    def solver(self) -> str:
        """``"nullspace"`` or the QP backend's name."""
        return self._solver

    @property
    def solver_settings(self) -> dict[str, Any]:
        """QP settings given at construction (a copy)."""
        return dict(self._settings)

    @property
    def objective(self) -> Objective:
        """The spec's objective."""
        return Objective(self._spec.objective)

    @property
    def bounds(self) -> ForceBounds:
        """The spec's force bounds (:class:`~shoulder_opt.actuators.ForceBounds`) [N]."""
        return self._spec.bounds

    @property
    def cylinders(self) -> tuple[HydraulicCylinder, ...] | None:
        """The spec's four hydraulic cylinders, or None for plain force bounds."""
        return self._spec.cylinders

    # ---------------------------------------------------------------------- solve
    def solve(
        self, angles: ArrayLike, torque: ArrayLike, previous: ArrayLike | AllocationResult | None = None
    ) -> AllocationResult:
        """Allocate at one pose.

        Args:
            angles: ZYX angles. Shape (3,) [rad].
            torque: required torque about C in the base frame (``J^T f``). Shape (3,) [N m].
            previous: previous forces (4,) [N] (all NaN: none) or an :class:`AllocationResult`
                (continuity and ``max_step``); None on the first sample.
        Returns:
            :class:`AllocationResult`.
        """
        t0 = _clock()
        q, tau = _array(angles, (3,), "angles", "rad"), _array(torque, (3,), "torque", "N m")
        prev = _NAN4 if previous is None else self._previous(previous)
        if self._qp is not None:
            if not np.all(np.isfinite(q)):
                raise _bad_input(angles=q)
            return self._solve_qp(self._robot.jacobian(q), tau, prev, t0)
        return self._exact_one_at_angles(q, tau, prev, t0)

    def solve_jacobian(
        self, J: ArrayLike, torque: ArrayLike, previous: ArrayLike | AllocationResult | None = None
    ) -> AllocationResult:
        """As :meth:`solve` with the Jacobian already known. J: Shape (4, 3) [m/rad]."""
        t0 = _clock()
        Ja, tau = _array(J, (N_LEGS, 3), "J", "m/rad"), _array(torque, (3,), "torque", "N m")
        prev = _NAN4 if previous is None else self._previous(previous)
        if self._qp is not None:
            return self._solve_qp(Ja, tau, prev, t0)
        out = np.empty(_OUT + 2)
        code = _allocate_one(Ja, tau, prev, self._params, out)
        if code < 0:
            code = self._recover(code, Ja, tau, prev, out, angles=None)
        return _result(out, STATUSES[code], SOLVER_EXACT, t0, 0)

    def _previous(self, previous) -> np.ndarray:
        if isinstance(previous, AllocationResult):
            return previous.forces
        return _array(previous, (N_LEGS,), "previous", "N")

    def _exact_one_at_angles(self, q, tau, prev, t0) -> AllocationResult:
        out = np.empty(_OUT_ANGLES + 2)
        code = _allocate_one_at_angles(q, self._m, self._a, tau, prev, self._params, out)
        if code < 0:
            code = self._recover(code, out[_OUT:_OUT_ANGLES].reshape(N_LEGS, 3), tau, prev, out, angles=q)
        return _result(out, STATUSES[code], SOLVER_EXACT, t0, 0)

    def _recover(self, code, J, tau, prev, out, angles) -> int:
        """A kernel's negative code: raise for bad input, or run the bounded least squares and finish."""
        if code == exact.CODE_BAD_INPUT:
            inputs = {"J": J} if angles is None else {"angles": angles}
            raise _bad_input(**inputs, torque=tau, previous=prev)
        ls = exact.least_squares_forces(self._spec, J, tau)
        return _checked(exact.allocate_one_from_least_squares(J, tau, prev, ls, self._params, out), out)

    def _solve_qp(self, J: np.ndarray, tau: np.ndarray, prev: np.ndarray, t0: float) -> AllocationResult:
        qp = self._qp
        if qp is None:
            raise AllocationError("internal: the QP path needs a QP solver")  # unreachable: solve() dispatches
        out = np.empty(_OUT + 2)
        if _allocate_one(J, tau, prev, self._params, out) == exact.CODE_BAD_INPUT:
            raise _bad_input(J=J, torque=tau, previous=prev)
        has_prev = not np.any(np.isnan(prev))  # NaN: no previous forces (e.g. a failed sample before)
        f, status, iterations = qp.solve(J, tau, prev if has_prev else None)
        exact.describe(J, tau, f, self._params, out)
        return _result(out, status, self._solver, t0, iterations)

    # ------------------------------------------------------------------- batches
    def solve_batch(self, angles: ArrayLike, torques: ArrayLike) -> BatchAllocationResult:
        """Exact allocation over N independent poses (no ``previous``).

        Args:
            angles: ZYX angles. Shape (N, 3) [rad].
            torques: Shape (N, 3) [N m].
        """
        t0 = _clock()
        q = _batch(angles, 3, "angles", "rad")
        tau = self._batch_torques(torques, q.shape[0])
        out, codes = self._exact_batch_at_angles(q, tau)
        return self._batch_result(out, codes, t0)

    def solve_batch_jacobian(self, J: ArrayLike, torques: ArrayLike) -> BatchAllocationResult:
        """As :meth:`solve_batch` with the Jacobians known. J: Shape (N, 4, 3) [m/rad]."""
        t0 = _clock()
        Ja = real_array(J, "J", "(N, 4, 3)", "m/rad", AllocationError)
        if Ja.ndim != 3 or Ja.shape[1:] != (N_LEGS, 3) or not np.all(np.isfinite(Ja)):
            raise AllocationError(f"J must be finite of shape (N, 4, 3) [m/rad], got shape {Ja.shape}")
        tau = self._batch_torques(torques, Ja.shape[0])
        out, codes = np.empty((Ja.shape[0], _OUT)), np.empty(Ja.shape[0], np.int8)
        exact.allocate_batch(Ja, tau, self._params, out, codes)
        self._recover_batch(Ja, tau, out, codes)
        return self._batch_result(out, codes, t0)

    def _batch_torques(self, torques, N: int) -> np.ndarray:
        if self._qp is not None:
            raise AllocationError("batch allocation is the exact path: use solver='nullspace'")
        tau = _batch(torques, 3, "torques", "N m")
        if tau.shape[0] != N:
            raise AllocationError(f"need one torque per pose, got {tau.shape[0]} torques for {N} poses")
        return tau

    def _exact_batch_at_angles(self, q, tau):
        out, codes = np.empty((q.shape[0], _OUT_ANGLES)), np.empty(q.shape[0], np.int8)
        exact.allocate_batch_at_angles(q, self._m, self._a, tau, self._params, out, codes)
        self._recover_batch(out[:, _OUT:].reshape(-1, N_LEGS, 3), tau, out, codes)
        return out, codes

    def _recover_batch(self, J, tau, out, codes) -> None:
        for i in np.flatnonzero(codes == exact.CODE_NEEDS_LSQ).tolist():
            ls = exact.least_squares_forces(self._spec, J[i], tau[i])
            codes[i] = _checked(
                exact.allocate_one_from_least_squares(J[i], tau[i], _NAN4, ls, self._params, out[i]), out[i]
            )

    @staticmethod
    def _batch_result(out, codes, t0) -> BatchAllocationResult:
        out.flags.writeable = codes.flags.writeable = False  # the result's arrays are read-only views
        return BatchAllocationResult(
            forces=out[:, 0:4],
            status=codes,
            internal_force=out[:, 15],
            torque_error=out[:, 4:7],
            margin=out[:, 16],
            min_force=out[:, 17],
            null_vectors=out[:, 7:11],
            minor_determinants=out[:, 11:15],
            near_singular=_read_only_flags(out[:, 18] != 0.0),
            solve_time=_clock() - t0,
        )

    # --------------------------------------------------------------- pressures
    def chamber_pressures(self, forces: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Chamber pressures ``(piston, rod)`` of each leg for forces (4,) or (N, 4) [N] -> [Pa].

        Needs hydraulic actuators (not plain ForceBounds). See
        :meth:`~shoulder_opt.actuators.HydraulicCylinder.chamber_pressures`.
        """
        cylinders = self._spec.cylinders
        if cylinders is None:
            raise AllocationError("chamber pressures need HydraulicCylinder actuators, not plain force bounds")
        f = real_array(forces, "forces", "(4,) or (N, 4)", "N", AllocationError)
        if f.shape[-1:] != (N_LEGS,) or f.ndim > 2:
            raise AllocationError(f"forces must have shape (4,) or (N, 4) [N], got {f.shape}")
        out = [cyl.chamber_pressures(f[..., i]) for i, cyl in enumerate(cylinders)]
        piston = np.stack([np.asarray(o.piston) for o in out], axis=-1)
        return piston, np.stack([np.asarray(o.rod) for o in out], axis=-1)


__all__ = ["SOLVER_EXACT", "AllocationStatus", "ForceAllocator"]

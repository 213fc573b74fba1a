"""``ForceAllocator``: actuator forces for a platform torque, every control sample."""

from __future__ import annotations

import math
import time

import numpy as np

from shoulder_opt._validation import as_vector_or_batch
from shoulder_opt.allocation import _compiled
from shoulder_opt.actuators import N_LEGS, as_force_bounds
from shoulder_opt.allocation.nullspace import solve_exact
from shoulder_opt.allocation.result import AllocationResult, AllocationStatus, BatchAllocationResult
from shoulder_opt.allocation.spec import make_spec
from shoulder_opt.errors import AllocationError
from shoulder_opt.kinematics.robot import HydraulicShoulder
from shoulder_opt.kinematics.robot import _zyx_entries
from shoulder_opt import so3

SOLVER_EXACT = "nullspace"
_clock = time.perf_counter
_from_buffer = AllocationResult._from_buffer
_STATUS_OF_CODE = _compiled.STATUS_OF_CODE
_NO_PREVIOUS = np.full(N_LEGS, math.nan)


def _floats(value, width: int, name: str, unit: str, allow_nan: bool = False) -> list:
    """Finite Python floats from a (width,) input; fast for float64 ndarrays; AllocationError otherwise."""
    if type(value) is np.ndarray and value.dtype == np.float64 and value.shape == (width,):
        out = value.tolist()
    else:
        try:
            arr = np.asarray(value, dtype=float)
        except (TypeError, ValueError) as exc:
            raise AllocationError(f"{name} must be numeric of shape ({width},) [{unit}], got {value!r}") from exc
        if arr.shape != (width,):
            raise AllocationError(f"{name} must have shape ({width},) [{unit}], got shape {arr.shape}")
        out = arr.tolist()
    if not math.isfinite(sum(out)) and not all(map(math.isfinite, out)):
        if allow_nan and not any(math.isinf(x) for x in out):
            return out
        raise AllocationError(f"{name} must be finite [{unit}], got {out}")
    return out


def _batch(value, width: int, name: str, unit: str) -> np.ndarray:
    """Finite float array of shape (N, width) (the shared check, with AllocationError)."""
    arr, single = as_vector_or_batch(value, width, name, unit, error=AllocationError)
    if single:
        raise AllocationError(f"{name} must have shape (N, {width}) [{unit}] for a batch, got shape ({width},)")
    return arr


class ForceAllocator:
    """Distribute a platform torque over the four actuators (``tau = J^T f``).

    Args:
        robot: kinematic model (default :class:`HydraulicShoulder`).
        actuators: :class:`~shoulder_opt.actuators.HydraulicCylinder` (default, all legs), four of
            them, :class:`~shoulder_opt.actuators.ForceBounds`, or ``(lower, upper)`` [N].
        objective: ``"min_norm"`` (default), ``"preload"``, ``"max_margin"`` or ``"min_max"``.
        preload: minimum push of every working leg [N]; default None (100 N for ``"preload"``);
            applies with any objective.
        solver: ``"nullspace"`` (exact, default) or a QP backend name of :mod:`shoulder_opt.qp`.
        weights: diagonal of ``W`` in ``f^T W f`` (scalar or (4,), > 0; default ones).
        continuity: weight ``rho`` of ``rho/2 |f - previous|^2`` (>= 0; default 0).
        max_step: per-sample force-step bound ``|f_i - previous_i| <= max_step`` [N] or None.
        failed: failed actuators (0-based legs): iterable of removed legs (zero force) or a mapping
            ``{leg: None | locked_force_N}``.
        singular_tol: three-leg inverse condition number flagged ``near_singular`` (default 1e-3).
        compiled: exact path only: use the numba kernels (``True``: required, error if numba is
            missing; ``False``: pure Python; ``None``, the default: if numba is installed). Both
            give the same forces; the kernels are about 6x faster per call and 10x batched. The
            first construction ever compiles them (about 10 s, then cached on disk).
        constraints: QP path only: ``(C (m, 4), l (m,), u (m,))``, extra ``l <= C f <= u``.
        torque_weight: QP path only: make the torque soft, ``+ 1/2 (J^T f - tau)^T S (J^T f - tau)``
            with ``S = diag(torque_weight)`` (scalar or (3,), > 0), instead of ``J^T f = tau``.
        solver_settings: QP path only: keyword settings for ``shoulder_opt.qp.make_solver``.

    ``solve`` never raises on finite input of the right shape; malformed input raises
    :class:`~shoulder_opt.errors.AllocationError`.
    """

    def __init__(self, robot=None, actuators=None, objective="min_norm", preload=None, solver=SOLVER_EXACT,
                 weights=None, continuity=0.0, max_step=None, failed=None, singular_tol=1e-3,
                 constraints=None, torque_weight=None, solver_settings=None, compiled=None) -> None:
        if robot is None:
            robot = HydraulicShoulder()
        if not isinstance(robot, HydraulicShoulder):
            raise AllocationError(f"robot must be a HydraulicShoulder, got {type(robot).__name__}")
        self.robot = robot
        bounds, cylinders = as_force_bounds(actuators)
        self.bounds = bounds
        self.cylinders = cylinders
        self.spec = make_spec(bounds, objective, weights, preload, continuity, max_step, failed, singular_tol)
        if not isinstance(solver, str):
            raise AllocationError(f"solver must be a string, got {solver!r}")
        self.solver = solver
        self._qp = None
        if solver == SOLVER_EXACT:
            if constraints is not None or torque_weight is not None or solver_settings:
                raise AllocationError(
                    "constraints, torque_weight and solver_settings need a QP solver (solver='osqp', 'daqp', ...); "
                    "the exact 'nullspace' path handles bounds, preload, continuity, max_step and failed actuators"
                )
        else:
            from shoulder_opt.allocation.qp_path import QPAllocation

            self._qp = QPAllocation(self.spec, solver, constraints, torque_weight, solver_settings or {})
        self._kernels = self._load_kernels(compiled)
        if self._kernels is not None:
            self._params = _compiled.params(self.spec)
            self._geom = np.vstack([robot._m, robot._a])

    def _load_kernels(self, compiled):
        if compiled is not None and not isinstance(compiled, bool):
            raise AllocationError(f"compiled must be True, False or None, got {compiled!r}")
        if compiled is False:
            return None
        if self._qp is not None:
            if compiled:
                raise AllocationError("compiled=True is for the exact 'nullspace' path, not a QP solver")
            return None
        kernels = _compiled.load()
        if kernels is None and compiled:
            raise AllocationError(f"compiled=True but the kernels are unavailable: {_compiled.unavailable_reason()}")
        if self.spec.failed:  # the three-leg path is pure Python
            return None
        return kernels

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()  # the kernels are a module: reloaded on unpickling
        state["_kernels"] = self._kernels is not None
        return state

    def __setstate__(self, state: dict) -> None:
        wanted = state.pop("_kernels")
        self.__dict__.update(state)
        self._kernels = _compiled.load() if wanted else None  # None where numba is missing

    @property
    def compiled(self) -> bool:
        """True if this allocator runs the compiled (numba) kernels."""
        return self._kernels is not None

    def __repr__(self) -> str:
        s = self.spec
        return (f"ForceAllocator(objective={s.objective.value!r}, solver={self.solver!r}, preload={s.preload}, "
                f"failed={dict(s.failed)}, compiled={self.compiled})")

    @property
    def objective(self):
        return self.spec.objective

    # ---------------------------------------------------------------------- solve
    def solve(self, angles, torque, previous=None) -> AllocationResult:
        """Allocate at one pose.

        Args:
            angles: ZYX angles. Shape (3,) [rad].
            torque: required torque about C in the base frame (``J^T f``). Shape (3,) [N m].
            previous: previous forces (4,) [N] or an :class:`AllocationResult` (continuity and
                ``max_step``); None on the first sample.
        Returns:
            :class:`AllocationResult`.
        """
        t0 = _clock()
        kernels = self._kernels
        if kernels is not None:
            prev = self._prev_array(previous)
            if prev is not None and type(angles) is np.ndarray and type(torque) is np.ndarray:
                try:
                    buf = kernels.single_angles(angles, torque, prev, self._params, self._geom)
                except TypeError:  # not float64 vectors: the checked path converts or explains
                    buf = None
                if buf is not None and buf[18] >= 0:
                    return _from_buffer(buf, _STATUS_OF_CODE[int(buf[18])], False, _clock() - t0, SOLVER_EXACT)
        tx, ty, tz = _floats(angles, 3, "angles", "rad")
        robot = self.robot
        _, units, points = robot._single_legs(_zyx_entries(tx, ty, tz))
        return self._solve(robot._single_jacobian(units, points), torque, previous, t0)

    def solve_jacobian(self, J, torque, previous=None) -> AllocationResult:
        """As :meth:`solve` with the Jacobian already known. J: Shape (4, 3) [m/rad]."""
        t0 = _clock()
        kernels = self._kernels
        if kernels is not None:
            prev = self._prev_array(previous)
            if prev is not None and type(J) is np.ndarray and type(torque) is np.ndarray:
                try:
                    buf = kernels.single(J, torque, prev, self._params)
                except TypeError:  # not float64 arrays of the right rank: the checked path
                    buf = None
                if buf is not None and buf[18] >= 0:
                    return _from_buffer(buf, _STATUS_OF_CODE[int(buf[18])], False, _clock() - t0, SOLVER_EXACT)
        try:
            Ja = np.asarray(J, dtype=float)
        except (TypeError, ValueError) as exc:
            raise AllocationError(f"J must be numeric of shape (4, 3), got {J!r}") from exc
        if Ja.shape != (N_LEGS, 3):
            raise AllocationError(f"J must have shape (4, 3) [m/rad], got shape {Ja.shape}")
        Jl = Ja.tolist()
        if not math.isfinite(sum(map(sum, Jl))):
            raise AllocationError("J must be finite [m/rad]")
        return self._solve(Jl, torque, previous, t0)

    def _prev_array(self, previous):
        """previous forces as a float64 array the kernels take, or None for the checked path."""
        if previous is None:
            return _NO_PREVIOUS
        if type(previous) is AllocationResult:
            return previous._buf  # forces are its first four entries
        if type(previous) is np.ndarray and previous.shape == (N_LEGS,):
            return previous
        return None

    def _solve(self, Jl, torque, previous, t0) -> AllocationResult:
        tau = _floats(torque, 3, "torque", "N m")
        prev = None
        if previous is not None:
            if isinstance(previous, AllocationResult):
                previous = previous.forces
            prev = _floats(previous, N_LEGS, "previous", "N", allow_nan=True)
            if not math.isfinite(sum(prev)):  # e.g. a failed QP sample before: no continuity
                prev = None
        if self._qp is None:
            f, status, n, DM, near = solve_exact(self.spec, Jl, tau, prev)
            iterations, solver = 0, SOLVER_EXACT
        else:
            f, status, n, DM, near, iterations = self._qp.solve(np.array(Jl), np.array(tau), prev)
            f = f.tolist()
            solver = self.solver
        return self._result(Jl, tau, f, status, n, DM, near, t0, solver, iterations)

    def _result(self, Jl, tau, f, status, n, DM, near, t0, solver, iterations) -> AllocationResult:
        f0, f1, f2, f3 = f
        if n is None:
            n0 = n1 = n2 = n3 = math.nan
        else:
            n0, n1, n2, n3 = n
        if status is AllocationStatus.SOLVER_FAILED:
            err0 = err1 = err2 = lam = margin = min_force = math.nan
        else:
            lo, hi = self.spec._lo, self.spec._hi
            (a0, a1, a2), (b0, b1, b2), (c0, c1, c2), (d0, d1, d2) = Jl
            err0 = a0 * f0 + b0 * f1 + c0 * f2 + d0 * f3 - tau[0]
            err1 = a1 * f0 + b1 * f1 + c1 * f2 + d1 * f3 - tau[1]
            err2 = a2 * f0 + b2 * f1 + c2 * f2 + d2 * f3 - tau[2]
            lam = n0 * f0 + n1 * f1 + n2 * f2 + n3 * f3
            margin = min_force = math.inf
            for i in self.spec._working:
                fi = f[i]
                gap = fi - lo[i] if fi - lo[i] < hi[i] - fi else hi[i] - fi
                if gap < margin:
                    margin = gap
                if fi < min_force:
                    min_force = fi
        D0, D1, D2, D3 = DM
        buf = np.array((f0, f1, f2, f3, err0, err1, err2, n0, n1, n2, n3, D0, D1, D2, D3, lam, margin, min_force, math.nan))
        return _from_buffer(buf, status, near, _clock() - t0, solver, iterations)

    # ------------------------------------------------------------------- batches
    def solve_batch(self, angles, torques) -> BatchAllocationResult:
        """Vectorised exact allocation over N poses (no ``previous``: samples are independent).

        Args:
            angles: Shape (N, 3) [rad]. torques: Shape (N, 3) [N m].
        """
        t0 = _clock()
        a = _batch(angles, 3, "angles", "rad")
        if self._kernels is not None:
            tau = self._batch_torques(torques, a.shape[0])
            out = self._kernels.batch_angles(a, tau, self._params, self._geom)
            return self._batch_from_kernel(out, None, a, tau, t0)
        J = self.robot._legs(so3.rotations_batch(a)).J
        return self._batch(J, torques, None, t0)

    def solve_batch_jacobian(self, J, torques, null_vectors=None) -> BatchAllocationResult:
        """As :meth:`solve_batch` with Jacobians (N, 4, 3) [m/rad] (and optionally unit null vectors
        (N, 4) with ``sum(n) > 0``) precomputed. The compiled kernels recompute n (it costs them
        less than reading it); the numpy path uses the given one."""
        t0 = _clock()
        try:
            J = np.asarray(J, dtype=float)
        except (TypeError, ValueError) as exc:
            raise AllocationError("J must be numeric of shape (N, 4, 3)") from exc
        if J.ndim != 3 or J.shape[1:] != (N_LEGS, 3) or not np.all(np.isfinite(J)):
            raise AllocationError(f"J must be finite of shape (N, 4, 3) [m/rad], got shape {J.shape}")
        if null_vectors is not None:
            null_vectors = _batch(null_vectors, N_LEGS, "null_vectors", "1")
            if null_vectors.shape[0] != J.shape[0]:
                raise AllocationError("null_vectors must have one row per Jacobian")
        if self._kernels is not None:
            tau = self._batch_torques(torques, J.shape[0])
            return self._batch_from_kernel(self._kernels.batch(J, tau, self._params), J, None, tau, t0)
        return self._batch(J, torques, null_vectors, t0)

    def _batch_torques(self, torques, N: int) -> np.ndarray:
        tau = _batch(torques, 3, "torques", "N m")
        if tau.shape[0] != N:
            raise AllocationError(f"need one torque per pose, got {tau.shape[0]} torques for {N} poses")
        if self._qp is not None:
            raise AllocationError("batch allocation is the vectorised exact path: use solver='nullspace'")
        return tau

    def _batch_from_kernel(self, out, J, angles, tau, t0) -> BatchAllocationResult:
        """BatchAllocationResult from the kernel buffers; samples handed back run the per-sample path."""
        codes = out[:, 18]
        status = np.full(out.shape[0], AllocationStatus.OPTIMAL.value, dtype="<U18")
        for code in (1, 2):
            status[codes == code] = _STATUS_OF_CODE[code].value
        for i in np.flatnonzero(codes < 0):  # infeasible torque or rank-deficient J
            Ji = self.robot.jacobian(angles[i]) if J is None else J[i]
            res = self._solve(Ji.tolist(), tau[i], None, t0)
            out[i, :18] = res._buf[:18]
            status[i] = res.status.value
        return BatchAllocationResult(
            forces=out[:, 0:4], status=status, internal_force=out[:, 15], torque_error=out[:, 4:7], margin=out[:, 16],
            min_force=out[:, 17], null_vectors=out[:, 7:11], solve_time=_clock() - t0,
        )

    def _batch(self, J, torques, null_vectors, t0) -> BatchAllocationResult:
        from shoulder_opt.allocation.batch import solve_exact_batch

        tau = self._batch_torques(torques, J.shape[0])
        f, status, n = solve_exact_batch(self.spec, J, tau, null_vectors)
        work = list(self.spec.working)
        lo, hi = self.bounds.lower[work], self.bounds.upper[work]
        fw = f[:, work]
        margin = np.minimum(fw - lo, hi - fw).min(axis=1)
        return BatchAllocationResult(
            forces=f, status=status, internal_force=(n * f).sum(axis=1),
            torque_error=(np.swapaxes(J, 1, 2) @ f[:, :, None])[:, :, 0] - tau, margin=margin, min_force=fw.min(axis=1),
            null_vectors=n, solve_time=_clock() - t0,
        )

    # --------------------------------------------------------------- pressures
    def chamber_pressures(self, forces):
        """Chamber pressures ``(piston, rod)`` of each leg for forces (4,) or (N, 4) [N] -> [Pa].

        Needs hydraulic actuators (not plain ForceBounds). See
        :meth:`~shoulder_opt.actuators.HydraulicCylinder.chamber_pressures`.
        """
        if self.cylinders is None:
            raise AllocationError("chamber pressures need HydraulicCylinder actuators, not plain force bounds")
        f = np.asarray(forces, dtype=float)
        if f.shape[-1:] != (N_LEGS,):
            raise AllocationError(f"forces must have shape (4,) or (N, 4) [N], got {f.shape}")
        out = [cyl.chamber_pressures(f[..., i]) for i, cyl in enumerate(self.cylinders)]
        return np.stack([np.asarray(o.piston) for o in out], axis=-1), np.stack([np.asarray(o.rod) for o in out], axis=-1)

"""The tracking problem, apart from how it is solved: :class:`TrackingProblem`.

A frozen, validated description of what the MPC optimises (horizon, sample time, weights,
constraints and their margins), accepted by both :class:`~shoulder_opt.mpc.TrackingMPC` (QP,
real-time iteration) and :class:`~shoulder_opt.mpc.NonlinearMPC` (CasADi NLP); the solver and
its options are passed to the controller separately. :func:`resolve` binds a problem to a robot
(stroke and workspace limits) into the :class:`MPCSettings` the controllers use.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from shoulder_opt._validation import as_integer, read_only, real_array
from shoulder_opt.actuators import HydraulicCylinder
from shoulder_opt.errors import ControlError
from shoulder_opt.kinematics import HydraulicShoulder

__all__ = ["MPCSettings", "TrackingProblem", "apply_leg_failure", "check_step_input", "leg_rate_bounds", "resolve"]


def _weight(value: object, name: str) -> tuple[float, float, float]:
    try:
        w = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ControlError(f"{name} must be a non-negative scalar or shape (3,), got {value!r}") from exc
    if w.ndim == 0:
        w = np.full(3, float(w))
    if isinstance(value, bool) or w.shape != (3,) or not np.all(np.isfinite(w)) or np.any(w < 0):
        raise ControlError(f"{name} must be a finite non-negative scalar or shape (3,), got {value!r}")
    return (float(w[0]), float(w[1]), float(w[2]))


def _positive(value: object, name: str, unit: str, allow_inf: bool = False) -> float:
    if isinstance(value, (str, bytes)):  # "0.01" is not a number (float() would take it)
        raise ControlError(f"{name} must be a positive number [{unit}], got {value!r}")
    try:
        v = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError) as exc:
        raise ControlError(f"{name} must be a positive number [{unit}], got {value!r}") from exc
    if isinstance(value, bool) or not (v > 0) or (math.isinf(v) and not allow_inf) or math.isnan(v):
        raise ControlError(f"{name} must be positive{'' if allow_inf else ' and finite'} [{unit}], got {value!r}")
    return v


def _fraction(value: object, name: str, unit: str) -> float:
    try:
        v = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError) as exc:
        raise ControlError(f"{name} must be a number >= 0 [{unit}], got {value!r}") from exc
    if isinstance(value, bool) or not (v >= 0) or not math.isfinite(v):
        raise ControlError(f"{name} must be finite and >= 0 [{unit}], got {value!r}")
    return v


def _flag(value: object, name: str) -> bool:
    """A bool (numpy's too); ControlError for anything else (``"False"`` is not False)."""
    if not isinstance(value, (bool, np.bool_)):
        raise ControlError(f"{name} must be True or False, got {value!r}")
    return bool(value)


#: largest horizon N a :class:`TrackingProblem` accepts [samples]. Measured (2 shared cores): the
#: sparse QP MPC's step time grows linearly, ~0.1 ms per sample of horizon with OSQP (0.1 s a step
#: at N = 1000, ten times the default 10 ms sample time; N = 100 000: 15 s to set up and 15 s a
#: step, so ``track --horizon 100000`` ran for hours without a word); the NMPC takes ~16 ms per
#: sample to build (16 s at N = 1000). 1000 samples also span 10 s at the default dt, 25 times
#: the 0.4 s the platform needs to cross its workspace (60 deg about x at 2.8 rad/s, the default
#: valve speeds): beyond that a longer horizon does not change the command.
MAX_HORIZON = 1000

#: largest ``TrackingProblem.relinearisations`` (each costs about one more QP solve)
MAX_RELINEARISATIONS = 100


def _penalty(value: object, name: str, unit: str) -> tuple[float, float]:
    try:
        v = np.asarray(value, dtype=float) if not isinstance(value, (str, bool)) else np.array([np.nan])
    except (TypeError, ValueError):
        v = np.array([np.nan])
    if v.shape != (2,) or not np.all(np.isfinite(v)) or np.any(v <= 0):
        raise ControlError(f"{name} must be two positive finite weights (stroke, workspace) [{unit}], got {value!r}")
    return (float(v[0]), float(v[1]))


def leg_rate_bounds(leg_rate_limit: object, actuators: object) -> tuple[np.ndarray, np.ndarray, str]:
    """Per-leg leg-rate bounds ``(lo (4,), hi (4,))`` [m/s] and where they came from.

    Priority: ``leg_rate_limit`` (scalar ``v`` -> ``[-v, v]``, or shape (4,)), then the
    actuators' no-load ``velocity_bounds`` (``HydraulicCylinder`` or a sequence of four; None:
    the default ``HydraulicCylinder()``).
    """
    if leg_rate_limit is not None:
        try:
            v = np.asarray(leg_rate_limit, dtype=float) if not isinstance(leg_rate_limit, bool) else np.array(np.nan)
        except (TypeError, ValueError):
            v = np.array(np.nan)
        if v.ndim == 0:
            v = np.full(4, float(v))
        if v.shape != (4,) or not np.all(np.isfinite(v)) or np.any(v <= 0):
            raise ControlError(
                f"leg_rate_limit must be a positive finite scalar or shape (4,) [m/s], got {leg_rate_limit!r}"
            )
        return -v, v.copy(), "leg_rate_limit"
    if actuators is None:
        actuators = HydraulicCylinder()
    acts = list(actuators) if isinstance(actuators, (list, tuple)) else [actuators] * 4
    if len(acts) != 4:
        raise ControlError(f"actuators must be one actuator model or a sequence of 4, got {len(acts)}")
    lo, hi = np.empty(4), np.empty(4)
    for i, act in enumerate(acts):
        vb = getattr(act, "velocity_bounds", None)
        if vb is None:
            raise ControlError(
                f"actuator {i} has no velocity_bounds (expected a HydraulicCylinder), got {type(act).__name__}"
            )
        lo[i], hi[i] = float(vb[0]), float(vb[1])
        if not (lo[i] < 0 < hi[i]):
            raise ControlError(f"actuator {i} velocity bounds must satisfy lower < 0 < upper [m/s], got {tuple(vb)}")
    return lo, hi, "actuators"


@dataclass(frozen=True)
class TrackingProblem:
    """What the tracking MPC optimises (both :class:`TrackingMPC` and :class:`NonlinearMPC`).

    Weights are normalised to tuples of three floats (a scalar applies to every axis); the
    penalties to pairs. Raises :class:`~shoulder_opt.errors.ControlError` on a bad value.

    Attributes:
        horizon: number of samples N, 1..:data:`MAX_HORIZON` (1000).
        dt: sample time [s].
        tracking_weight: ``Q`` on the SO(3) tracking error [1/rad^2], scalar or (3,).
        terminal_weight: ``Q_N`` (None: ``Q``).
        input_weight: ``R`` on omega [s^2/rad^2].
        input_change_weight: ``S`` on the change of omega between samples [s^2/rad^2] (the first
            change relative to the last command).
        max_angular_acceleration: bound on each component of ``(omega_k - omega_{k-1}) / dt``
            [rad/s^2] (``inf`` for none).
        leg_rate_limit: leg-rate bound [m/s], scalar (``|ldot_i| <= v``) or shape (4,); overrides
            the actuator model. None: the no-load ``velocity_bounds`` of ``actuators``.
        actuators: ``HydraulicCylinder`` or a sequence of four (None: the default cylinder).
        workspace_margin [rad], stroke_margin [m]: tighten the workspace / stroke bounds (they
            absorb the second-order linearisation error, ~1e-4 rad after an abrupt plan change).
        leg_rate_margin: fraction in [0, 1) by which the leg-rate bounds are tightened (the bound
            holds at the start of each sample; J changes by ~1 % over a sample at 2 rad/s).
        clip_reference: clip reference angles into the (tightened) workspace box.
        soft_constraints: re-solve with soft stroke / workspace limits when the hard QP is
            infeasible or fails (status ``SOLVED_SOFT``); False: fall back at once.
        constraint_penalty: L1 weights of the soft limits ``(stroke [1/m], workspace [1/rad])``.
        constraint_penalty_quadratic: their quadratic weights ``([1/m^2], [1/rad^2])``.
        relinearisations: largest number of re-linearisations per sample of the QP MPC
            (:class:`TrackingMPC`; the NMPC solves the NLP itself): after each QP solve the plan
            is checked at its own poses (:class:`~shoulder_opt.mpc.PlanCheck`); while it exceeds
            a limit by more than ``plan_tolerance`` (the soft limits: beyond the QP's planned
            slack), the QP is linearised again along that plan and re-solved, warm started at
            it (an SQP iteration). 0 (default): real-time iteration, one QP per sample.
        plan_tolerance: the excess of the plan that triggers a re-linearisation [m/s for leg
            rates, m for strokes, rad for angles] (default 1e-4: no default margin is smaller, so a
            plan within it keeps the robot's and the valves' own limits); for
            :class:`NonlinearMPC`, the largest excess of its command over the leg-rate bounds at
            the measured pose for the step to be ``ok`` (ipopt's own ``constr_viol_tol`` is 1e-4).
    """

    horizon: int = 20
    dt: float = 0.01
    tracking_weight: object = 1e3
    terminal_weight: object = None
    input_weight: object = 1e-3
    input_change_weight: object = 1e-1
    max_angular_acceleration: float = 50.0
    leg_rate_limit: object = None
    actuators: object = None
    workspace_margin: float = 1e-3
    stroke_margin: float = 1e-4
    leg_rate_margin: float = 0.02
    clip_reference: bool = True
    soft_constraints: bool = True
    constraint_penalty: tuple[float, float] = (1e4, 1e3)
    constraint_penalty_quadratic: tuple[float, float] = (1e4, 1e2)
    relinearisations: int = 0
    plan_tolerance: float = 1e-4

    def __post_init__(self) -> None:
        h = self.horizon
        as_integer(
            h,
            "horizon",
            1,
            MAX_HORIZON,
            what="(number of samples; the step time grows linearly with it: see shoulder_opt.mpc.problem.MAX_HORIZON)",
            error=ControlError,
        )
        Q = _weight(self.tracking_weight, "tracking_weight")
        if not any(q > 0 for q in Q):
            raise ControlError("tracking_weight must have a positive entry (nothing to track otherwise)")
        R = _weight(self.input_weight, "input_weight")
        S = _weight(self.input_change_weight, "input_change_weight")
        if not all(r + s > 0 for r, s in zip(R, S, strict=True)):
            raise ControlError(
                "input_weight + input_change_weight must be positive on each axis (P must be positive definite)"
            )
        hi = leg_rate_bounds(self.leg_rate_limit, self.actuators)[1]
        rm = _fraction(self.leg_rate_margin, "leg_rate_margin", "1")
        if not rm < 1:
            raise ControlError(f"leg_rate_margin must be a fraction in [0, 1), got {self.leg_rate_margin!r}")
        acts = self.actuators
        for name, value in (
            ("horizon", int(h)),
            ("dt", _positive(self.dt, "dt", "s")),
            ("tracking_weight", Q),
            (
                "terminal_weight",
                None if self.terminal_weight is None else _weight(self.terminal_weight, "terminal_weight"),
            ),
            ("input_weight", R),
            ("input_change_weight", S),
            (
                "max_angular_acceleration",
                _positive(self.max_angular_acceleration, "max_angular_acceleration", "rad/s^2", allow_inf=True),
            ),
            ("leg_rate_limit", None if self.leg_rate_limit is None else tuple(float(v) for v in hi)),
            ("actuators", tuple(acts) if isinstance(acts, list) else acts),
            ("workspace_margin", _fraction(self.workspace_margin, "workspace_margin", "rad")),
            ("stroke_margin", _fraction(self.stroke_margin, "stroke_margin", "m")),
            ("leg_rate_margin", rm),
            ("clip_reference", _flag(self.clip_reference, "clip_reference")),
            ("soft_constraints", _flag(self.soft_constraints, "soft_constraints")),
            ("constraint_penalty", _penalty(self.constraint_penalty, "constraint_penalty", "1/m, 1/rad")),
            (
                "constraint_penalty_quadratic",
                _penalty(self.constraint_penalty_quadratic, "constraint_penalty_quadratic", "1/m^2, 1/rad^2"),
            ),
            (
                "relinearisations",
                as_integer(
                    self.relinearisations,
                    "relinearisations",
                    0,
                    MAX_RELINEARISATIONS,
                    what="(QP solves per sample beyond the first)",
                    error=ControlError,
                ),
            ),
            ("plan_tolerance", _positive(self.plan_tolerance, "plan_tolerance", "m/s, m, rad")),
        ):
            object.__setattr__(self, name, value)  # normalise the frozen fields (validated above)


@dataclass(frozen=True)
class MPCSettings:
    """A :class:`TrackingProblem` bound to a robot: the arrays the controllers use.

    ``Q``, ``Q_terminal``, ``R``, ``S`` (3,); ``rate_lo``, ``rate_hi`` (4,) [m/s] after the
    margin, ``rate_limit_lo``, ``rate_limit_hi`` (4,) [m/s] the physical bounds before it,
    ``rate_source``; ``stroke = (l_min, l_max)`` [m] and ``theta_max`` [rad] after the margins;
    ``dw`` = bound on each component of omega's change per sample [rad/s]. Arrays read-only.
    """

    problem: TrackingProblem
    horizon: int
    dt: float
    Q: np.ndarray
    Q_terminal: np.ndarray
    R: np.ndarray
    S: np.ndarray
    rate_lo: np.ndarray
    rate_hi: np.ndarray
    rate_source: str
    stroke: tuple[float, float]
    theta_max: float
    dw: float
    rate_limit_lo: np.ndarray
    rate_limit_hi: np.ndarray


def resolve(robot: HydraulicShoulder, problem: TrackingProblem) -> MPCSettings:
    """Bind ``problem`` to ``robot`` (stroke and workspace limits); raises ControlError when a margin
    does not fit the robot's limits."""
    if not isinstance(robot, HydraulicShoulder):
        raise ControlError(f"robot must be a HydraulicShoulder, got {type(robot).__name__}")
    if not isinstance(problem, TrackingProblem):
        raise ControlError(f"problem must be a TrackingProblem or None, got {type(problem).__name__}")
    p = problem
    g = robot.geometry
    if not p.workspace_margin < g.workspace_limit:
        raise ControlError(
            f"workspace_margin must lie in [0, workspace_limit = {g.workspace_limit}) [rad], got {p.workspace_margin!r}"
        )
    if not p.stroke_margin < (g.stroke_max - g.stroke_min) / 2:
        raise ControlError(f"stroke_margin must lie in [0, half the stroke) [m], got {p.stroke_margin!r}")
    lo, hi, src = leg_rate_bounds(p.leg_rate_limit, p.actuators)
    rm = p.leg_rate_margin
    return MPCSettings(
        problem=p,
        horizon=p.horizon,
        dt=p.dt,
        Q=read_only(p.tracking_weight),
        Q_terminal=read_only(p.tracking_weight if p.terminal_weight is None else p.terminal_weight),
        R=read_only(p.input_weight),
        S=read_only(p.input_change_weight),
        rate_lo=read_only(lo * (1 - rm)),
        rate_hi=read_only(hi * (1 - rm)),
        rate_source=src,
        stroke=(g.stroke_min + p.stroke_margin, g.stroke_max - p.stroke_margin),
        theta_max=g.workspace_limit - p.workspace_margin,
        dw=p.max_angular_acceleration * p.dt,
        rate_limit_lo=read_only(lo),
        rate_limit_hi=read_only(hi),
    )


#: largest |angle| a controller step accepts as a measured pose or reference [rad]: larger finite
#: angles cannot come from a sensor or a trajectory (and lose their meaning modulo 2 pi); the step
#: returns ``invalid_input`` without solving
MAX_ANGLE = 100.0


def plausible_step_input(angles: np.ndarray, reference: np.ndarray) -> bool:
    """True when every entry of ``angles`` and ``reference`` is at most :data:`MAX_ANGLE` in magnitude."""
    return bool(np.abs(angles).max() <= MAX_ANGLE and np.abs(reference).max() <= MAX_ANGLE)


def fallback_command(J: np.ndarray, omega: np.ndarray, rate_lo: np.ndarray, rate_hi: np.ndarray) -> np.ndarray | None:
    """``omega`` (3,) [rad/s] made admissible at the Jacobian ``J`` (4, 3): projected so that no leg
    with ``rate_lo == rate_hi`` (stuck, ``[0, 0]``) moves, then scaled down into
    ``rate_lo <= J omega <= rate_hi`` (4,) [m/s]. None when the result is not finite or still
    violates a bound (then the only safe command is zero)."""
    w = np.array(omega, dtype=np.float64)
    fixed = rate_lo == rate_hi
    if fixed.any():
        Jf = J[fixed]
        w = w - np.linalg.pinv(Jf) @ (Jf @ w)  # the component that moves no fixed leg
    with np.errstate(all="ignore"):
        ld = J @ w
        scale = 1.0
        for i in range(len(ld)):
            if fixed[i]:
                continue
            if ld[i] > rate_hi[i]:
                scale = min(scale, rate_hi[i] / ld[i])
            elif ld[i] < rate_lo[i]:
                scale = min(scale, rate_lo[i] / ld[i])
        w = w * max(scale, 0.0)
        ld = J @ w
    tol = 1e-12 * (1.0 + np.abs(np.where(np.isfinite(rate_hi), rate_hi, 0.0)))
    if not (np.all(np.isfinite(w)) and np.all(ld <= rate_hi + tol) and np.all(ld >= rate_lo - tol)):
        return None
    return w


def check_step_input(angles: object, reference: object, N: int) -> tuple[np.ndarray, np.ndarray]:
    """Validate ``angles`` (3,) and ``reference`` (N+1, 3), finite [rad], raising ControlError.
    Returns C-contiguous float64 copies-or-views ``(angles, reference)``."""
    a = real_array(angles, "angles", "(3,)", "rad", ControlError)
    r = real_array(reference, "reference", (N + 1, 3), "rad", ControlError)
    if a.shape != (3,):
        raise ControlError(f"angles must have shape (3,) [rad], got shape {a.shape}")
    if r.shape != (N + 1, 3):
        raise ControlError(f"reference must have shape (horizon + 1, 3) = ({N + 1}, 3) [rad], got shape {r.shape}")
    if not (np.isfinite(a).all() and np.isfinite(r).all()):
        raise ControlError("angles and reference must be finite [rad]")
    return a, r


def apply_leg_failure(
    settings: MPCSettings,
    rate_lo: np.ndarray,
    rate_hi: np.ndarray,
    failed: dict[int, str],
    leg: object,
    mode: str | None,
) -> None:
    """Write the rate bounds of leg ``leg`` (0..3) for a failure ``mode`` into ``rate_lo``, ``rate_hi``
    (4,) [m/s] and ``failed`` (leg -> mode): ``"stuck"`` -> ``[0, 0]``, ``"limp"`` -> unbounded,
    None -> the bounds of ``settings`` again. Raises ControlError on a bad leg or mode."""
    i = as_integer(leg, "leg", 0, 3, error=ControlError)
    if mode is None:
        failed.pop(i, None)
        rate_lo[i], rate_hi[i] = settings.rate_lo[i], settings.rate_hi[i]
    elif mode == "stuck":
        failed[i] = mode
        rate_lo[i] = rate_hi[i] = 0.0
    elif mode == "limp":
        failed[i] = mode
        rate_lo[i], rate_hi[i] = -np.inf, np.inf
    else:
        raise ControlError(f"mode must be 'stuck', 'limp' or None, got {mode!r}")

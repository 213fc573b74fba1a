"""Settings shared by the QP-based and the nonlinear MPC: weights, bounds, input checks."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from shoulder_opt.errors import ControlError
from shoulder_opt.kinematics import HydraulicShoulder

#: leg-rate bound used when neither ``leg_rate_limit`` nor an actuator model is available [m/s]:
#: about the no-load extension speed of the default cylinder (12 L/min through a 25 mm bore)
DEFAULT_LEG_RATE_LIMIT = 0.4


def _weight(value, name: str) -> np.ndarray:
    try:
        w = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ControlError(f"{name} must be a non-negative scalar or shape (3,), got {value!r}") from exc
    if w.ndim == 0:
        w = np.full(3, float(w))
    if w.shape != (3,) or not np.all(np.isfinite(w)) or np.any(w < 0):
        raise ControlError(f"{name} must be a finite non-negative scalar or shape (3,), got {value!r}")
    return w


def _positive(value, name: str, unit: str, allow_inf: bool = False) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise ControlError(f"{name} must be a positive number [{unit}], got {value!r}") from exc
    if isinstance(value, bool) or not (v > 0) or (math.isinf(v) and not allow_inf) or math.isnan(v):
        raise ControlError(f"{name} must be positive{'' if allow_inf else ' and finite'} [{unit}], got {value!r}")
    return v


def leg_rate_bounds(leg_rate_limit, actuators) -> tuple[np.ndarray, np.ndarray, str]:
    """Per-leg leg-rate bounds ``(lo (4,), hi (4,))`` [m/s] and where they came from.

    Priority: ``leg_rate_limit`` (scalar ``v`` -> ``[-v, v]``, or shape (4,)), then the
    actuators' no-load ``velocity_bounds`` (``HydraulicCylinder`` or a sequence of four), then
    the constant :data:`DEFAULT_LEG_RATE_LIMIT`; when ``actuators`` is None the default
    ``shoulder_opt.actuators.HydraulicCylinder()`` is used if that module is installed.
    """
    if leg_rate_limit is not None:
        v = np.asarray(leg_rate_limit, dtype=float) if not isinstance(leg_rate_limit, bool) else np.array(np.nan)
        if v.ndim == 0:
            v = np.full(4, float(v))
        if v.shape != (4,) or not np.all(np.isfinite(v)) or np.any(v <= 0):
            raise ControlError(f"leg_rate_limit must be a positive finite scalar or shape (4,) [m/s], got {leg_rate_limit!r}")
        return -v, v.copy(), "leg_rate_limit"
    if actuators is None:
        try:
            from shoulder_opt.actuators import HydraulicCylinder
        except ImportError:
            v = np.full(4, DEFAULT_LEG_RATE_LIMIT)
            return -v, v, "default constant"
        actuators = HydraulicCylinder()
    acts = list(actuators) if isinstance(actuators, (list, tuple)) else [actuators] * 4
    if len(acts) != 4:
        raise ControlError(f"actuators must be one actuator model or a sequence of 4, got {len(acts)}")
    lo, hi = np.empty(4), np.empty(4)
    for i, a in enumerate(acts):
        vb = getattr(a, "velocity_bounds", None)
        if vb is None:
            raise ControlError(f"actuator {i} has no velocity_bounds (expected a HydraulicCylinder), got {type(a).__name__}")
        lo[i], hi[i] = float(vb[0]), float(vb[1])
        if not (lo[i] < 0 < hi[i]):
            raise ControlError(f"actuator {i} velocity bounds must satisfy lower < 0 < upper [m/s], got {tuple(vb)}")
    return lo, hi, "actuators"


@dataclass(frozen=True)
class MPCSettings:
    """Validated settings common to both MPCs (see :class:`TrackingMPC` for their meaning)."""

    horizon: int
    dt: float
    Q: np.ndarray
    Q_terminal: np.ndarray
    R: np.ndarray
    S: np.ndarray
    rate_lo: np.ndarray
    rate_hi: np.ndarray
    rate_source: str
    stroke: tuple
    theta_max: float
    dw: float
    rate_limit_lo: np.ndarray  # physical bounds before the margin [m/s]
    rate_limit_hi: np.ndarray


def make_settings(robot, horizon, dt, leg_rate_limit, actuators, tracking_weight, terminal_weight, input_weight,
                  input_change_weight, max_angular_acceleration, workspace_margin, stroke_margin,
                  leg_rate_margin=0.0) -> MPCSettings:
    if not isinstance(robot, HydraulicShoulder):
        raise ControlError(f"robot must be a HydraulicShoulder, got {type(robot).__name__}")
    if isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer)) or horizon < 1:
        raise ControlError(f"horizon must be a positive integer (number of samples), got {horizon!r}")
    dt = _positive(dt, "dt", "s")
    Q = _weight(tracking_weight, "tracking_weight")
    if not np.any(Q > 0):
        raise ControlError("tracking_weight must have a positive entry (nothing to track otherwise)")
    QN = Q if terminal_weight is None else _weight(terminal_weight, "terminal_weight")
    R = _weight(input_weight, "input_weight")
    S = _weight(input_change_weight, "input_change_weight")
    if not np.all(R + S > 0):
        raise ControlError("input_weight + input_change_weight must be positive on each axis (P must be positive definite)")
    lo, hi, src = leg_rate_bounds(leg_rate_limit, actuators)
    try:
        rm = float(leg_rate_margin)
    except (TypeError, ValueError) as exc:
        raise ControlError(f"leg_rate_margin must be a fraction in [0, 1), got {leg_rate_margin!r}") from exc
    if not 0 <= rm < 1:
        raise ControlError(f"leg_rate_margin must be a fraction in [0, 1), got {leg_rate_margin!r}")
    plo, phi = lo.copy(), hi.copy()
    lo, hi = lo * (1 - rm), hi * (1 - rm)
    amax = _positive(max_angular_acceleration, "max_angular_acceleration", "rad/s^2", allow_inf=True)
    g = robot.geometry
    wm = float(workspace_margin)
    sm = float(stroke_margin)
    if not (0 <= wm < g.workspace_limit):
        raise ControlError(f"workspace_margin must lie in [0, workspace_limit) [rad], got {workspace_margin!r}")
    if not (0 <= sm < (g.stroke_max - g.stroke_min) / 2):
        raise ControlError(f"stroke_margin must lie in [0, half the stroke) [m], got {stroke_margin!r}")
    return MPCSettings(int(horizon), dt, Q, QN, R, S, lo, hi, src, (g.stroke_min + sm, g.stroke_max - sm),
                       g.workspace_limit - wm, amax * dt, plo, phi)


def check_step_input(angles, reference, N: int) -> tuple[np.ndarray, np.ndarray]:
    """Validate ``angles`` (3,) and ``reference`` (N+1, 3), finite, raising ControlError."""
    try:
        a = np.asarray(angles, dtype=float)
        r = np.asarray(reference, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ControlError(f"angles (3,) [rad] and reference ({N + 1}, 3) [rad] must be numeric") from exc
    if a.shape != (3,):
        raise ControlError(f"angles must have shape (3,) [rad], got shape {a.shape}")
    if r.shape != (N + 1, 3):
        raise ControlError(f"reference must have shape (horizon + 1, 3) = ({N + 1}, 3) [rad], got shape {r.shape}")
    if not (np.isfinite(a).all() and np.isfinite(r).all()):
        raise ControlError("angles and reference must be finite [rad]")
    return a, r

"""Reference orientation trajectories for the shoulder.

Every trajectory gives, at any time ``t`` [s] (scalar or array of shape (N,)), the ZYX angles
``(theta_x, theta_y, theta_z)`` [rad], their rates and accelerations, and the platform angular
velocity and acceleration in the BASE frame: ``omega = E(theta) @ theta_dot`` with
``E = euler_rate_matrix(theta)`` and ``omega_dot = E_dot @ theta_dot + E @ theta_ddot``.

Point-to-point and sampled trajectories hold their end poses outside ``[0, duration]`` (zero
velocity); periodic ones (cone, figure-eight) are defined for every ``t >= 0`` (held at their
``t = 0`` pose before). At construction each trajectory is checked against the workspace
``|theta| <= workspace_limit`` (default pi/6) on a dense grid (1 ms spacing, at least 4001
points, plus every knot) and refused with :class:`ControlError` if it leaves it; pass
``workspace_limit=None`` to build one that leaves the workspace on purpose (the MPC then clips).

CSV convention (:meth:`SampledTrajectory.from_csv`): comma-separated columns
``t [s], theta_x [rad], theta_y [rad], theta_z [rad]``; an optional non-numeric header line;
lines starting with ``#`` are comments. Times strictly increasing. Interpolated by a C2 cubic
spline (scipy ``CubicSpline``, not-a-knot), so velocity and acceleration are continuous inside.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike
from scipy.interpolate import CubicHermiteSpline, CubicSpline

from shoulder_opt._validation import as_finite_scalar, as_integer, as_vector, real_array
from shoulder_opt.errors import ControlError

__all__ = [
    "ConeTrajectory",
    "CubicWaypointTrajectory",
    "FigureEightTrajectory",
    "MinimumJerkTrajectory",
    "SampledTrajectory",
    "Trajectory",
    "TrajectorySample",
    "book_trajectory",
]

DEFAULT_WORKSPACE_LIMIT = math.pi / 6


@dataclass(frozen=True)
class TrajectorySample:
    """A trajectory evaluated at times ``t`` (leading axis N, dropped for a scalar time).

    Attributes:
        times: Shape () or (N,) [s].
        angles: ZYX angles. Shape (3,) or (N, 3) [rad].
        angle_rates: Shape (3,) or (N, 3) [rad/s].
        angle_accelerations: Shape (3,) or (N, 3) [rad/s^2].
        omega: angular velocity in the base frame. Shape (3,) or (N, 3) [rad/s].
        omega_dot: angular acceleration in the base frame. Shape (3,) or (N, 3) [rad/s^2].
    """

    times: np.ndarray
    angles: np.ndarray
    angle_rates: np.ndarray
    angle_accelerations: np.ndarray
    omega: np.ndarray
    omega_dot: np.ndarray


#: bounds on the knots of the spline trajectories (their divided differences stay finite)
MAX_TIME, MIN_KNOT_STEP, MAX_ANGLE = 1e9, 1e-9, 100.0


def _as_times(t) -> tuple[np.ndarray, bool]:
    arr = real_array(t, "time", "() or (N,)", "s", ControlError)
    if arr.ndim > 1:
        raise ControlError(f"time must be a scalar or shape (N,) [s], got shape {arr.shape}")
    if not np.all(np.abs(arr) <= MAX_TIME):
        raise ControlError(f"time must be finite with |t| <= {MAX_TIME:g} [s]")
    return np.atleast_1d(arr), arr.ndim == 0


def _positive(value, name: str, unit: str) -> float:
    out = as_finite_scalar(value, name, unit, error=ControlError)
    if out <= 0.0:
        raise ControlError(f"{name} must be positive [{unit}], got {out}")
    if unit == "s" and not MIN_KNOT_STEP <= out <= MAX_TIME:
        raise ControlError(f"{name} must lie in [{MIN_KNOT_STEP:g}, {MAX_TIME:g}] [s], got {out}")
    return out


def _omega_terms(q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``omega = E qd`` and ``omega_dot = E_dot qd + E qdd`` for (N, 3) arrays (ZYX, base frame)."""
    ty, tz = q[:, 1], q[:, 2]
    dty, dtz = qd[:, 1], qd[:, 2]
    cy, sy, cz, sz = np.cos(ty), np.sin(ty), np.cos(tz), np.sin(tz)
    E = np.zeros((len(q), 3, 3))
    E[:, 0, 0], E[:, 1, 0], E[:, 2, 0] = cz * cy, sz * cy, -sy
    E[:, 0, 1], E[:, 1, 1] = -sz, cz
    E[:, 2, 2] = 1.0
    Ed = np.zeros_like(E)
    Ed[:, 0, 0] = -sz * dtz * cy - cz * sy * dty
    Ed[:, 1, 0] = cz * dtz * cy - sz * sy * dty
    Ed[:, 2, 0] = -cy * dty
    Ed[:, 0, 1], Ed[:, 1, 1] = -cz * dtz, -sz * dtz
    omega = np.einsum("nij,nj->ni", E, qd)
    omega_dot = np.einsum("nij,nj->ni", Ed, qd) + np.einsum("nij,nj->ni", E, qdd)
    return omega, omega_dot


class Trajectory(ABC):
    """Base class: an orientation reference ``theta(t)`` with analytic derivatives.

    Subclasses implement :meth:`_evaluate` on an array of times and set ``duration`` [s]
    (``math.inf`` for periodic trajectories) and ``_knots`` (times that must be checked).
    """

    duration: float = math.inf
    _knots: np.ndarray = np.zeros(0)

    @abstractmethod
    def _evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Angles, rates, accelerations at times ``t`` (N,): three arrays (N, 3)."""

    def _check_horizon(self) -> float:
        """Time span over which the workspace check runs [s]."""
        return self.duration

    def _check_workspace(self, limit) -> None:
        """Check the angles on a 1 ms grid (and at the knots) over :meth:`_check_horizon`: finite
        always, within ``limit`` unless it is None. Freezes the stored arrays first."""
        for name, value in list(vars(self).items()):
            if isinstance(value, np.ndarray) and value.flags.writeable:
                frozen = value.copy()  # never the caller's array
                frozen.flags.writeable = False
                setattr(self, name, frozen)
        if limit is not None:
            limit = _positive(limit, "workspace_limit", "rad")
        span = self._check_horizon()
        n = min(max(4001, math.ceil(span / 1e-3) + 1), 1_000_001)  # 1 ms steps, at most 1e6 of them
        t = np.union1d(np.linspace(0.0, span, n), self._knots[(self._knots >= 0) & (self._knots <= span)])
        with np.errstate(all="ignore"):
            q, qd, qdd = self._evaluate(t)
        finite = np.isfinite(q).all(axis=1) & np.isfinite(qd).all(axis=1) & np.isfinite(qdd).all(axis=1)
        if not finite.all():
            k = int(np.argmin(finite))
            raise ControlError(
                f"{type(self).__name__} is not finite at t = {t[k]:.4f} s (angles {q[k].tolist()} rad): "
                "its data overflow (velocities, knots or amplitudes beyond reason)"
            )
        if limit is None:
            return
        excess = np.abs(q) - limit
        worst = np.unravel_index(np.argmax(excess), excess.shape)
        if excess[worst] > 1e-9:
            raise ControlError(
                f"{type(self).__name__} leaves the workspace |theta| <= {math.degrees(limit):.3f} deg: "
                f"theta_{'xyz'[worst[1]]} = {math.degrees(q[worst]):.3f} deg at t = {t[worst[0]]:.4f} s "
                "(pass workspace_limit=None to allow it and let the controller clip)"
            )

    def evaluate(self, t: ArrayLike) -> TrajectorySample:
        """Everything at time(s) ``t`` [s] (scalar or shape (N,)). See :class:`TrajectorySample`."""
        times, single = _as_times(t)
        q, qd, qdd = self._evaluate(times)
        omega, omega_dot = _omega_terms(q, qd, qdd)
        if times is t:
            times = times.copy()  # the sample keeps its own times, not the caller's array
        if single:
            return TrajectorySample(times[0], q[0], qd[0], qdd[0], omega[0], omega_dot[0])
        return TrajectorySample(times, q, qd, qdd, omega, omega_dot)

    def angles(self, t: ArrayLike) -> np.ndarray:
        """ZYX angles at ``t``. Shape (3,) or (N, 3) [rad]."""
        times, single = _as_times(t)
        q = self._evaluate(times)[0]
        return q[0] if single else q

    def angular_velocity(self, t: ArrayLike) -> np.ndarray:
        """Angular velocity in the base frame at ``t``. Shape (3,) or (N, 3) [rad/s]."""
        return self.evaluate(t).omega

    def angular_acceleration(self, t: ArrayLike) -> np.ndarray:
        """Angular acceleration in the base frame at ``t``. Shape (3,) or (N, 3) [rad/s^2]."""
        return self.evaluate(t).omega_dot

    def sample(self, times: ArrayLike) -> np.ndarray:
        """ZYX angles at the given times (N,). Shape (N, 3) [rad]."""
        times, _ = _as_times(times)
        return self._evaluate(times)[0]

    def horizon(self, t0: float, dt: float, n: int) -> np.ndarray:
        """MPC reference: angles at ``t0 + k dt`` for ``k = 0..n``. Shape (n + 1, 3) [rad]."""
        t0 = as_finite_scalar(t0, "t0", "s", error=ControlError)
        dt = _positive(dt, "dt", "s")
        as_integer(n, "n", 0, error=ControlError)
        return self._evaluate(t0 + dt * np.arange(int(n) + 1))[0]


class MinimumJerkTrajectory(Trajectory):
    """Minimum-jerk point to point: ``theta = a + (b - a) s(t/T)``, ``s = 10 u^3 - 15 u^4 + 6 u^5``.

    Zero velocity and acceleration at both ends; held at ``start`` for ``t < 0`` and at ``end``
    for ``t > duration``. Monotone in each angle, so the endpoint check is exact.

    Args:
        start, end: ZYX angles. Shape (3,) [rad].
        duration: motion time T [s], > 0.
        workspace_limit: bound on every angle [rad], or None for no check.
    """

    def __init__(
        self, start: ArrayLike, end: ArrayLike, duration: float, workspace_limit: float | None = DEFAULT_WORKSPACE_LIMIT
    ) -> None:
        self.start = as_vector(start, 3, "start", "rad", error=ControlError)
        self.end = as_vector(end, 3, "end", "rad", error=ControlError)
        if not (np.abs(self.start).max() <= MAX_ANGLE and np.abs(self.end).max() <= MAX_ANGLE):
            raise ControlError(f"start and end must lie within +-{MAX_ANGLE:g} rad, got {self.start}, {self.end}")
        self.duration = _positive(duration, "duration", "s")
        self._knots = np.array([0.0, self.duration])
        self._check_workspace(workspace_limit)

    def _evaluate(self, t):
        T = self.duration
        u = np.clip(t / T, 0.0, 1.0)[:, None]
        inside = ((t > 0) & (t < T))[:, None]
        s = u**3 * (10 - 15 * u + 6 * u**2)
        sd = 30 * u**2 * (1 - u) ** 2 / T * inside
        sdd = 60 * u * (1 - u) * (1 - 2 * u) / T**2 * inside
        d = self.end - self.start
        return self.start + d * s, d * sd, d * sdd


class _Spline(Trajectory):
    """Shared parts of the spline trajectories: knot checks, held at the first / last knot."""

    def _set_knots(self, times: ArrayLike, values: ArrayLike, name: str) -> tuple[np.ndarray, np.ndarray]:
        t = real_array(times, "times", "(K,)", "s", ControlError)
        q = real_array(values, name, "(K, 3)", "rad", ControlError)
        if t.ndim != 1 or t.size < 2:
            raise ControlError(f"times must have shape (K,) with K >= 2 [s], got shape {t.shape}")
        if q.shape != (t.size, 3):
            raise ControlError(f"{name} must have shape ({t.size}, 3) [rad], got shape {q.shape}")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(q))):
            raise ControlError(f"times and {name} must be finite")
        if np.any(np.diff(t) <= 0):
            raise ControlError(f"times must increase strictly [s], got {t.tolist()}")
        # beyond these the spline's divided differences overflow: no trajectory looks like that
        if not (np.abs(t).max() <= MAX_TIME and np.diff(t).min() >= MIN_KNOT_STEP and np.abs(q).max() <= MAX_ANGLE):
            raise ControlError(
                f"knots must satisfy |t| <= {MAX_TIME:g} s, knot steps >= {MIN_KNOT_STEP:g} s and "
                f"|{name}| <= {MAX_ANGLE:g} rad"
            )
        self.times = self._knots = t
        self.duration = float(t[-1])
        return t, q

    def _evaluate(self, t):
        tc = np.clip(t, self.times[0], self.times[-1])
        inside = ((t >= self.times[0]) & (t <= self.times[-1]))[:, None]
        return self._spline(tc), self._spline(tc, 1) * inside, self._spline(tc, 2) * inside


class CubicWaypointTrajectory(_Spline):
    """Cubic segments through waypoints (Hermite): each segment a cubic matching the waypoint
    angles and velocities at its ends; velocities default to zero (rest at every waypoint).

    Args:
        times: strictly increasing waypoint times, first one 0. Shape (K,) [s], K >= 2.
        waypoints: ZYX angles. Shape (K, 3) [rad].
        velocities: angle rates at the waypoints. Shape (K, 3) [rad/s] or None (zeros).
        workspace_limit: bound on every angle [rad], or None for no check.
    """

    def __init__(
        self,
        times: ArrayLike,
        waypoints: ArrayLike,
        velocities: ArrayLike | None = None,
        workspace_limit: float | None = DEFAULT_WORKSPACE_LIMIT,
    ) -> None:
        t, w = self._set_knots(times, waypoints, "waypoints")
        if t[0] != 0.0:
            raise ControlError(f"times must start at 0 and increase strictly [s], got {t.tolist()}")
        if velocities is None:
            v = np.zeros_like(w)
        else:
            v = real_array(velocities, "velocities", w.shape, "rad/s", ControlError)
        if v.shape != w.shape or not np.all(np.isfinite(v)):
            raise ControlError(f"velocities must be finite of shape {w.shape} [rad/s], got shape {v.shape}")
        self.waypoints = w
        with np.errstate(all="ignore"):  # overflowing data: refused by the check below
            self._spline = CubicHermiteSpline(t, w, v, axis=0)
        self._check_workspace(workspace_limit)


def book_trajectory(workspace_limit: float | None = DEFAULT_WORKSPACE_LIMIT) -> CubicWaypointTrajectory:
    """The book's verification trajectory (NOTES.md): cubic rest-to-rest segments through
    (30, 0, 0) deg at 0 s, (0, 30, -30) deg at 1 s and (30, 0, 0) deg at 2 s."""
    w = np.radians([[30.0, 0.0, 0.0], [0.0, 30.0, -30.0], [30.0, 0.0, 0.0]])
    return CubicWaypointTrajectory([0.0, 1.0, 2.0], w, workspace_limit=workspace_limit)


class _Periodic(Trajectory):
    """Shared parts of the periodic sweeps: amplitude envelope ramped in by a minimum-jerk
    ``s(t / ramp)`` (no ramp: starts on the curve), centre offset, period."""

    def __init__(
        self,
        amplitude: ArrayLike,
        period: float,
        center: ArrayLike = (0.0, 0.0, 0.0),
        ramp: float = 0.0,
        workspace_limit: float | None = DEFAULT_WORKSPACE_LIMIT,
    ) -> None:
        a = np.atleast_1d(real_array(amplitude, "amplitude", "() or (2,)", "rad", ControlError))
        if a.shape == (1,):
            a = np.repeat(a, 2)
        if a.shape != (2,) or not np.all(np.abs(a) <= MAX_ANGLE) or np.any(a < 0):
            raise ControlError(f"amplitude must be a non-negative scalar or shape (2,) [rad], got {amplitude!r}")
        self.amplitude = a
        self.period = _positive(period, "period", "s")
        self.center = as_vector(center, 3, "center", "rad", error=ControlError)
        self.ramp = as_finite_scalar(ramp, "ramp", "s", error=ControlError)
        if not 0 <= self.ramp <= MAX_TIME:
            raise ControlError(f"ramp must lie in [0, {MAX_TIME:g}] [s], got {self.ramp}")
        self.duration = math.inf
        self._check_workspace(workspace_limit)

    def _check_horizon(self) -> float:
        return self.ramp + self.period

    @abstractmethod
    def _shape(self, phase: np.ndarray, w: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Unit-amplitude (x, y) curve and its time derivatives at ``phase = w t``: (N, 2) each."""

    def _evaluate(self, t):
        tt = np.maximum(t, 0.0)
        w = 2 * math.pi / self.period
        f, fd, fdd = self._shape(w * tt, w)
        if self.ramp > 0:
            u = np.clip(tt / self.ramp, 0, 1)[:, None]
            g = u**3 * (10 - 15 * u + 6 * u**2)
            gd = 30 * u**2 * (1 - u) ** 2 / self.ramp
            gdd = 60 * u * (1 - u) * (1 - 2 * u) / self.ramp**2
            f, fd, fdd = g * f, gd * f + g * fd, gdd * f + 2 * gd * fd + g * fdd
        after = (t >= 0)[:, None]
        q = np.tile(self.center, (len(t), 1))
        qd, qdd = np.zeros_like(q), np.zeros_like(q)
        q[:, :2] += self.amplitude * f
        qd[:, :2] = self.amplitude * fd * after
        qdd[:, :2] = self.amplitude * fdd * after
        return q, qd, qdd


class ConeTrajectory(_Periodic):
    """Cone sweep: the platform tilts by ``amplitude`` about a direction turning at ``2 pi / period``:
    ``theta_x = c_x + a_x sin(w t)``, ``theta_y = c_y + a_y cos(w t)``, ``theta_z = c_z``.

    Args:
        amplitude: tilt amplitude, scalar or ``(a_x, a_y)`` [rad].
        period: time per revolution [s].
        center: ZYX angles of the cone axis. Shape (3,) [rad].
        ramp: amplitude ramp-in time from the centre [s] (0: start on the cone at ``(c_x, c_y + a_y)``).
        workspace_limit: bound on every angle [rad], or None for no check.
    """

    def _shape(self, ph, w):
        s, c = np.sin(ph), np.cos(ph)
        return (np.stack((s, c), -1), np.stack((w * c, -w * s), -1), np.stack((-w * w * s, -w * w * c), -1))


class FigureEightTrajectory(_Periodic):
    """Figure-eight (lemniscate of Gerono): ``theta_x = c_x + a_x sin(w t)``,
    ``theta_y = c_y + a_y sin(2 w t)``, ``theta_z = c_z``; starts at the centre.

    Args: as :class:`ConeTrajectory`.
    """

    def _shape(self, ph, w):
        s1, c1, s2, c2 = np.sin(ph), np.cos(ph), np.sin(2 * ph), np.cos(2 * ph)
        return (
            np.stack((s1, s2), -1),
            np.stack((w * c1, 2 * w * c2), -1),
            np.stack((-w * w * s1, -4 * w * w * s2), -1),
        )


class SampledTrajectory(_Spline):
    """Trajectory through sampled angles, interpolated by a C2 cubic spline (not-a-knot).

    Held at the first/last sample outside ``[times[0], times[-1]]``; ``times[0]`` may be > 0.

    Args:
        times: strictly increasing. Shape (K,) [s], K >= 2.
        angles: ZYX angles. Shape (K, 3) [rad].
        workspace_limit: bound on every angle [rad] (the spline is checked between samples too),
            or None for no check.
    """

    def __init__(
        self, times: ArrayLike, angles: ArrayLike, workspace_limit: float | None = DEFAULT_WORKSPACE_LIMIT
    ) -> None:
        t, self.samples = self._set_knots(times, angles, "angles")
        self._spline = CubicSpline(t, self.samples, axis=0)
        self._check_workspace(workspace_limit)

    @classmethod
    def from_csv(cls, path: str | Path, workspace_limit: float | None = DEFAULT_WORKSPACE_LIMIT) -> SampledTrajectory:
        """Read ``t [s], theta_x, theta_y, theta_z [rad]`` rows (optional header, ``#`` comments)."""
        if not isinstance(path, (str, Path)):
            raise ControlError(f"path must be a file path (str or Path), got {type(path).__name__}")
        p = Path(path)
        try:
            lines = p.read_text(encoding="utf-8").splitlines()
        except OSError as exc:
            raise ControlError(f"cannot read trajectory CSV {str(p)!r}: {exc}") from exc
        except UnicodeDecodeError as exc:
            raise ControlError(f"trajectory CSV {str(p)!r} is not UTF-8 text (binary file?): {exc.reason}") from exc
        rows: list[list[float]] = []
        for number, line in enumerate(lines, start=1):
            text = line.strip()
            if not text or text.startswith("#"):
                continue
            fields = [f.strip() for f in text.split(",")]
            try:
                values = [float(f) for f in fields]
            except ValueError as exc:
                if not rows and number == next(
                    i for i, l in enumerate(lines, 1) if l.strip() and not l.strip().startswith("#")
                ):
                    continue  # header line
                raise ControlError(
                    f"{p}: line {number}: expected 4 numbers 't, theta_x, theta_y, theta_z', got {text!r}"
                ) from exc
            if len(values) != 4:
                raise ControlError(
                    f"{p}: line {number}: expected 4 columns (t [s], theta_x, theta_y, theta_z [rad]), "
                    f"got {len(values)}"
                )
            rows.append(values)
        if len(rows) < 2:
            raise ControlError(
                f"{p}: need at least 2 data rows (t [s], theta_x, theta_y, theta_z [rad]), got {len(rows)}"
            )
        data = np.array(rows)
        return cls(data[:, 0], data[:, 1:], workspace_limit=workspace_limit)

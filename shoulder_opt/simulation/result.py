"""Recorded closed-loop run and its summary (tracking error, constraint margins, step times)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from shoulder_opt import so3
from shoulder_opt.mpc import MPCStatus


@dataclass(frozen=True)
class SimulationResult:
    """Time series of one closed-loop run, K samples at ``times`` (leading axis K).

    Attributes:
        times: (K,) [s]. angles: true ZYX angles (K, 3) [rad]. estimated_angles: (K, 3) [rad].
        reference: reference angles as given by the trajectory (K, 3) [rad] (may leave the workspace).
        tracking_error: SO(3) angle between the true pose and the reference clipped into the
            workspace box (K,) [rad].
        lengths: true leg lengths (K, 4) [m]. measured_lengths: noisy (K, 4) [m].
        commanded_leg_rates: MPC command (K, 4) [m/s]. leg_rates: realised leg rates at the end of
            each sample (K, 4) [m/s]. omega: commanded angular velocity (K, 3) [rad/s].
        forces: allocated forces (K, 4) [N], or None without allocator.
        status: :class:`~shoulder_opt.mpc.MPCStatus` per sample. iterations: solver iterations (K,).
        reference_clipped: (K,) bool. estimator_time, mpc_time, allocation_time: (K,) [s].
        stroke: (l_min, l_max) [m]. leg_rate_bounds: (lo (4,), hi (4,)) [m/s].
        workspace_limit [rad]. failure: the LegFailure or None. components: names used.
        sensor_fault: the injected SensorFault or None.
        estimator_status, estimator_fault: the estimator's status and fault class per sample (K,)
            (strings; "" where the estimator gives none). estimator_faulty_leg: the leg it
            attributes a fault to (K,) int, -1 for none. innovations: the filter's innovations
            (K, 4) [m], or None for estimators without.

    The arrays are read-only (the simulation keeps no reference to them).
    """

    times: np.ndarray
    angles: np.ndarray
    estimated_angles: np.ndarray
    reference: np.ndarray
    tracking_error: np.ndarray
    lengths: np.ndarray
    measured_lengths: np.ndarray
    commanded_leg_rates: np.ndarray
    leg_rates: np.ndarray
    omega: np.ndarray
    forces: np.ndarray | None
    status: tuple
    iterations: np.ndarray
    reference_clipped: np.ndarray
    estimator_time: np.ndarray
    mpc_time: np.ndarray
    allocation_time: np.ndarray
    stroke: tuple
    leg_rate_bounds: tuple
    workspace_limit: float
    failure: Any = None  # the LegFailure (simulation.closed_loop) or None
    components: dict = field(default_factory=dict)
    sensor_fault: Any = None  # the SensorFault (simulation.closed_loop) or None
    estimator_status: tuple = ()
    estimator_fault: tuple = ()
    estimator_faulty_leg: np.ndarray | None = None
    innovations: np.ndarray | None = None

    def __post_init__(self) -> None:
        for value in vars(self).values():
            if isinstance(value, np.ndarray):
                value.flags.writeable = False
        object.__setattr__(self, "status", tuple(MPCStatus(s) for s in self.status))

    @property
    def step_time(self) -> np.ndarray:
        """Whole control step (estimate + MPC + allocation) per sample (K,) [s]."""
        return self.estimator_time + self.mpc_time + self.allocation_time

    @property
    def estimate_error(self) -> np.ndarray:
        """SO(3) angle between the estimated and the true pose per sample (K,) [rad] (NaN where
        the estimate is NaN)."""
        Re = so3.rotations_batch(np.ascontiguousarray(np.nan_to_num(self.estimated_angles)))
        Rt = so3.rotations_batch(np.ascontiguousarray(self.angles))
        err = so3.angles_between_batch(Re, Rt)
        return np.where(np.all(np.isfinite(self.estimated_angles), axis=1), err, np.nan)

    def sensor_fault_isolation(self) -> tuple[int | None, float | None]:
        """``(leg, delay [s])``: the first leg the estimator attributes a fault to at or after the
        injected sensor fault's onset, and the time from the onset to that sample (None, None
        without a sensor fault or when no leg is named)."""
        f = self.sensor_fault
        if f is None or self.estimator_faulty_leg is None:
            return None, None
        after = np.flatnonzero((self.times >= f.time - 1e-12) & (self.estimator_faulty_leg >= 0))
        if len(after) == 0:
            return None, None
        k = int(after[0])
        return int(self.estimator_faulty_leg[k]), float(self.times[k] - f.time)

    def _healthy(self) -> np.ndarray:
        """(K, 4) mask of legs whose rate bound applies (a failed leg is excluded after failing)."""
        mask = np.ones(self.lengths.shape, dtype=bool)
        if self.failure is not None:
            mask[self.times >= self.failure.time - 1e-12, self.failure.leg] = False
        return mask

    def margins(self) -> dict:
        """Worst constraint margins over the run (negative = violated): ``stroke`` [m],
        ``leg_rate`` [m/s] (realised rates of the healthy legs), ``workspace`` [rad]."""
        lo, hi = self.stroke
        st = float(np.min(np.minimum(self.lengths - lo, hi - self.lengths)))
        rlo, rhi = self.leg_rate_bounds
        m = np.minimum(rhi - self.leg_rates, self.leg_rates - rlo)
        rate = float(np.min(np.where(self._healthy(), m, np.inf)))
        ws = float(np.min(self.workspace_limit - np.abs(self.angles)))
        return {"stroke": st, "leg_rate": rate, "workspace": ws}

    def summary(self, settle_time: float = 0.5) -> dict:
        """Numbers of the run: RMS / max tracking error after ``settle_time`` [deg], margins,
        step-time median / p99 / max [ms], fallback count. A run that ends before ``settle_time``
        is summarised over all its samples, and ``settle_time_s`` is then 0."""
        after = self.times >= settle_time
        if not np.any(after):  # the whole run, and say so
            settle_time, after = 0.0, np.ones(len(self.times), dtype=bool)
        e = np.degrees(self.tracking_error[after])
        st = self.step_time * 1e3
        out = {
            "samples": len(self.times),
            "rms_error_deg": float(np.sqrt(np.mean(e**2))),
            "max_error_deg": float(np.max(e)),
            "settle_time_s": float(settle_time),
            "margins": self.margins(),
            "step_ms": {"median": float(np.median(st)), "p99": float(np.percentile(st, 99)), "max": float(np.max(st))},
            "mpc_ms": {
                "median": float(np.median(self.mpc_time) * 1e3),
                "p99": float(np.percentile(self.mpc_time, 99) * 1e3),
            },
            "fallbacks": int(sum(not s.ok for s in self.status)),
            "soft_solves": int(sum(s is MPCStatus.SOLVED_SOFT for s in self.status)),
            "clipped_samples": int(np.sum(self.reference_clipped)),
        }
        if self.forces is not None and np.any(np.isfinite(self.forces)):
            out["max_abs_force_N"] = float(np.nanmax(np.abs(self.forces)))
        ee = np.degrees(self.estimate_error[after])
        ee = ee[np.isfinite(ee)]
        out["estimate_rms_deg"] = float(np.sqrt(np.mean(ee**2))) if len(ee) else math.nan
        out["estimate_max_deg"] = float(np.max(ee)) if len(ee) else math.nan
        leg, delay = self.sensor_fault_isolation()
        out["sensor_fault_leg"], out["sensor_fault_delay_s"] = leg, delay
        return out

    def json_summary(self, settle_time: float = 0.5) -> dict:
        """The flat summary that ``shoulder-opt track --json`` writes: ``tracking_rms_deg``,
        ``tracking_max_deg`` (after ``settle_time`` [s]), ``step_median_ms``, ``step_p99_ms``,
        ``fallbacks``, ``estimate_rms_deg``, ``estimate_max_deg`` (estimate vs truth, after
        ``settle_time``), ``sensor_fault_leg`` (0-based as isolated, or None),
        ``sensor_fault_delay_s`` (None when not isolated or no fault), ``margins`` (``stroke_m``,
        ``leg_rate_m_per_s``, ``workspace_rad``) and the rest of :meth:`summary` (NaN written as None)."""
        s = self.summary(settle_time)
        flat = {
            "tracking_rms_deg": s["rms_error_deg"],
            "tracking_max_deg": s["max_error_deg"],
            "step_median_ms": s["step_ms"]["median"],
            "step_p99_ms": s["step_ms"]["p99"],
            "fallbacks": s["fallbacks"],
            "estimate_rms_deg": s["estimate_rms_deg"],
            "estimate_max_deg": s["estimate_max_deg"],
            "sensor_fault_leg": s["sensor_fault_leg"],
            "sensor_fault_delay_s": s["sensor_fault_delay_s"],
            "estimator": self.components.get("estimator"),
            "sensor_fault": None
            if self.sensor_fault is None
            else {
                "kind": self.sensor_fault.kind,
                "leg": int(self.sensor_fault.leg),
                "size": float(self.sensor_fault.size),
                "time_s": float(self.sensor_fault.time),
            },
            "samples": s["samples"],
            "settle_time_s": s["settle_time_s"],
            "margins": {  # the units in the names (the printed table shows mm, mm/s and deg)
                "stroke_m": s["margins"]["stroke"],
                "leg_rate_m_per_s": s["margins"]["leg_rate"],
                "workspace_rad": s["margins"]["workspace"],
            },
            "soft_solves": s["soft_solves"],
            "clipped_samples": s["clipped_samples"],
        }
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in flat.items()}

    def format_summary(self, settle_time: float = 0.5) -> str:
        """Human-readable multi-line summary."""
        s = self.summary(settle_time)
        m = s["margins"]
        c = self.components
        fb = c.get("fallback_solver")
        fb_text = ""
        duration = self.times[-1] + (self.times[1] - self.times[0] if len(self.times) > 1 else 0)
        if fb:
            fb_text = f", fallback solver {fb} on {sum(x == fb for x in c.get('step_solvers', ()))} samples"
        lines = [
            (
                f"controller {c.get('controller', '?')} (solver {c.get('solver', '?')}{fb_text}), "
                f"estimator {c.get('estimator', '?')}, allocation {c.get('allocator', '?')}"
            ),
            (
                f"samples {s['samples']} over {duration:.2f} s"
                f", fallbacks {s['fallbacks']}, soft-limit solves {s['soft_solves']}, reference clipped on "
                f"{s['clipped_samples']} samples"
            ),
            (f"tracking error after {s['settle_time_s']:g} s: " if s["settle_time_s"] > 0 else "tracking error: ")
            + f"RMS {s['rms_error_deg']:.3f} deg, "
            f"max {s['max_error_deg']:.3f} deg; estimate error RMS {s['estimate_rms_deg']:.3f} deg, "
            f"max {s['estimate_max_deg']:.3f} deg",
            (
                f"worst margins (negative = violated): stroke {m['stroke'] * 1e3:+.2f} mm, "
                f"leg rate {m['leg_rate'] * 1e3:+.2f} mm/s, workspace {math.degrees(m['workspace']):+.3f} deg"
            ),
            (
                f"control step (estimate + MPC + allocation): median {s['step_ms']['median']:.3f} ms, "
                f"p99 {s['step_ms']['p99']:.3f} ms, max {s['step_ms']['max']:.3f} ms "
                f"(MPC alone: median {s['mpc_ms']['median']:.3f} ms)"
            ),
        ]
        if "max_abs_force_N" in s:
            lines.append(f"largest leg force |f| {s['max_abs_force_N']:.1f} N")
        if self.sensor_fault is not None:
            f = self.sensor_fault
            leg, delay = s["sensor_fault_leg"], s["sensor_fault_delay_s"]
            found = "not isolated" if leg is None else f"attributed to leg {leg + 1} after {delay:.3f} s"
            lines.append(f"sensor fault {f.kind} on leg {f.leg + 1} (of 1..4) at {f.time:g} s: {found}")
        return "\n".join(lines)

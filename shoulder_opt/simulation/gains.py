"""Gains of the physical plant's controllers: the allocation cascade and the independent servos.

Every gain is a field with its unit; the frozen dataclasses check them once, at construction
(positive and finite, stored as float).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

from shoulder_opt._validation import as_finite_scalar
from shoulder_opt.errors import ControlError

__all__ = ["CascadeGains", "ServoGains", "positive"]


def positive(value: float, name: str, unit: str) -> float:
    """``value`` as a float, or :class:`~shoulder_opt.errors.ControlError` naming ``name`` and
    ``unit`` unless it is a positive and finite real number (not a bool or a string)."""
    v = as_finite_scalar(value, name, unit, ControlError)
    if not v > 0:
        raise ControlError(f"{name} must be positive and finite [{unit}], got {value!r}")
    return v


def _gain(default: float, unit: str) -> Any:
    """A positive gain field of ``default`` in ``unit`` (checked in ``__post_init__``)."""
    return field(default=default, metadata={"unit": unit})


def _check_gains(gains: Any) -> None:
    """Every :func:`_gain` field of the frozen dataclass ``gains`` positive and finite, as float."""
    for f in fields(gains):
        if "unit" in f.metadata:
            value = positive(getattr(gains, f.name), f"{type(gains).__name__}.{f.name}", f.metadata["unit"])
            object.__setattr__(gains, f.name, value)


@dataclass(frozen=True)
class CascadeGains:
    """Gains of the allocation cascade (defaults tuned for the default geometry, cylinders and a
    5 kg payload; see ``docs/physical_plant.md``).

    Attributes:
        attitude_bandwidth: ``w_c`` of the SO(3) PD [rad/s]: ``k_R = w_c^2``, ``k_w = 2 zeta_c w_c``
            (below the force loops' ``w_f``; 80 before the force loops were inverted exactly).
        attitude_damping: ``zeta_c`` [1].
        force_bandwidth: ``w_f`` of the per-leg force loops [rad/s] (``fdot = w_f (e + w_i int e)``;
            on the issue's scenario 400 rad/s goes unstable, 300 works with less margin).
        force_integral: ``w_i`` of their integral action [rad/s].
        observer_bandwidth: ``w_o`` of the pose observer [rad/s] (damping 0.8).
        disturbance_bandwidth: ``w_d`` of its disturbance state [rad/s]: the angular acceleration
            the measured forces do not explain (a lock's reaction, a biased sensor, friction).
        preload: allocator preload set-point [N] (every working leg pushes at least this).
        momentum_bandwidth: ``k_o`` of the momentum residual [1/s].
        torque_threshold: momentum residual that flags a locked leg / sensor bias [N m].
        force_threshold: force residual that flags a limp leg [N] (with both of its chambers
            below 15 % of supply pressure).
        leak_threshold: continuity residual that flags a leaking cylinder [m^3/s].
        leak_coefficient: leakage coefficient beyond the model's, fitted to the continuity residual
            against the chambers' pressure difference, that flags a leaking cylinder [m^3/(s Pa)]
            (catches a leak where the pressure difference, and so the leaking flow, is small; a
            faulty cylinder's default ``fault_leakage`` is 2e-11), when the flow the fit explains
            (coefficient x RMS pressure difference) also exceeds ``leak_fit_flow`` [m^3/s] (a
            healthy cylinder's stays below 1.0e-6 on the issue's scenario).
        confirm_time: a residual must stay above its threshold this long [s].
        stuck_window: a leg whose row fits the torque residual (a suspect) is decided at least this
            long [s] after the onset: locked when the plan moved it more than ``stuck_motion`` [m]
            and it moved (the motion both its chambers' pressures imply) less than a third of that
            (of the legs whose rows fit, only that one; near-parallel rows both stop, and then the
            one that stopped exactly: every other moved 3x its share and 0.1 ``stuck_motion`` more); a
            biased pressure sensor when the two chambers' continuity disagreed around the onset by
            a step of more than ``bias_step``; no fault of that leg when it moved more than
            ``stuck_motion`` and 0.6 of the plan's motion. Otherwise it stays a suspect (no command
            along its row) until the evidence tells.
        stuck_motion: see ``stuck_window`` [m].
        bias_step: see ``stuck_window`` [Pa] (a sensor's reading jumped in one sample: the bias is
            that step; a lock steps neither chamber).
        feedforward: leg rate of the flow feed-forward ``Q = A ldot``: ``"measured"`` (``J omega``
            of the observer, the default) or ``"planned"`` (``J omega_d``).
        continuity: the allocator's weight on ``|f - f_prev|^2`` [1] (>= 0; smooths active-set switches).
        lock_rate: a leg the plan moved faster than this [m/s] whose two chambers' continuity both
            imply less than half of that motion in one sample is locked (no wait for the
            torque residual; if there is one, it must lie along the leg's Jacobian row).
        replan_distance: the MPC plans from the desired pose ``R_d``; when ``R_d`` and the
            estimate are further apart than this [rad], ``R_d`` restarts from the estimate.
        lock_settle_time: after a detected lock, with ``fault_reaction="track"``, the cascade holds
            the pose it estimated at the detection until this long [s] (>= 0) after the lock's
            first evidence (the monitor's ``fault_onset``; a lock found later is not held), then
            tracks the part of the reference the working legs reach. The lock's impact leaves the platform spinning;
            holding first stops that spin, and tracking at once (0) stays on it for a few ms: over
            40 locks, tracking is up to 0.035 deg worse than holding still 6-16 ms after the lock
            with 0, and at no sample with 0.02 s (docs/physical_plant.md).
    """

    attitude_bandwidth: float = _gain(140.0, "rad/s")
    attitude_damping: float = _gain(0.9, "1")
    force_bandwidth: float = _gain(250.0, "rad/s")
    force_integral: float = _gain(30.0, "rad/s")
    observer_bandwidth: float = _gain(60.0, "rad/s")
    disturbance_bandwidth: float = _gain(10.0, "rad/s")
    preload: float = _gain(200.0, "N")
    momentum_bandwidth: float = _gain(100.0, "1/s")
    torque_threshold: float = _gain(4.0, "N m")
    force_threshold: float = _gain(120.0, "N")
    leak_threshold: float = _gain(4.0e-6, "m^3/s")
    leak_coefficient: float = _gain(4.5e-12, "m^3/(s Pa)")
    leak_fit_flow: float = _gain(1.5e-6, "m^3/s")
    confirm_time: float = _gain(0.005, "s")
    stuck_window: float = _gain(0.002, "s")
    stuck_motion: float = _gain(0.15e-3, "m")
    bias_step: float = _gain(2.0e5, "Pa")
    feedforward: str = "measured"
    continuity: float = 0.0
    replan_distance: float = _gain(0.035, "rad")
    lock_rate: float = _gain(0.03, "m/s")
    lock_settle_time: float = 0.02

    def __post_init__(self) -> None:
        if self.feedforward not in ("planned", "measured"):
            raise ControlError(f"CascadeGains.feedforward must be 'planned' or 'measured', got {self.feedforward!r}")
        _check_gains(self)
        rho = as_finite_scalar(self.continuity, "CascadeGains.continuity", "1", ControlError)
        if not rho >= 0:
            raise ControlError(f"CascadeGains.continuity must be finite and >= 0 [1], got {self.continuity!r}")
        object.__setattr__(self, "continuity", rho)
        settle = as_finite_scalar(self.lock_settle_time, "CascadeGains.lock_settle_time", "s", ControlError)
        if not settle >= 0:
            raise ControlError(
                f"CascadeGains.lock_settle_time must be finite and >= 0 [s], got {self.lock_settle_time!r}"
            )
        object.__setattr__(self, "lock_settle_time", settle)


@dataclass(frozen=True)
class ServoGains:
    """Gains of the independent leg-length servos.

    Attributes:
        position_gain: ``k_p`` [1/s] (leg-length loop bandwidth).
        integral_gain: ``k_i`` [1/s^2].
    """

    position_gain: float = _gain(40.0, "1/s")
    integral_gain: float = _gain(200.0, "1/s^2")

    def __post_init__(self) -> None:
        _check_gains(self)

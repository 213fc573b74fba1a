"""Per-leg hydraulic control shared by the physical plant's controllers: the nominal leg model,
the force loops that invert the valve's orifice law, and one control sample's output."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from shoulder_opt.hydraulics import (
    P_AA,
    P_AP,
    P_BETA,
    P_CL,
    P_KV,
    P_PS,
    P_PT,
    HydraulicLeg,
    chamber_volumes,
    valve_flows,
)

__all__ = ["ControlOutput", "NominalLeg", "force_commands", "spool_for_force_rate"]

_MIN_DP = 2.0e5  # smallest pressure drop used to invert the orifice law [Pa]


@dataclass(frozen=True)
class ControlOutput:
    """One control sample: ``command`` (4,) valve commands [1]; ``forces`` (4,) the force set-points
    [N] (NaN for the servos); ``angles`` (3,) the estimate [rad]; ``fault`` the detected
    ``(leg, kind)`` or None; ``mpc_status`` the last MPC status (str)."""

    command: np.ndarray
    forces: np.ndarray
    angles: np.ndarray
    fault: tuple[int, str] | None
    mpc_status: str


_jit = numba.njit(cache=True, nogil=True, error_model="numpy")


@_jit
def spool_for_force_rate(row: np.ndarray, length: float, pA: float, pB: float, rate: float, target: float) -> float:
    """Spool position [1] in ``[-1, 1]`` at which the force rate of the leg is ``target`` [N/s] at the
    current pressures [Pa], length [m] and leg rate ``rate`` [m/s] (continuity with the orifice
    law inverted exactly, by bisection: ``fdot(x) = beta (A_p Q_A(x) / V_A - A_a Q_B(x) / V_B) -
    beta (A_p^2 / V_A + A_a^2 / V_B) ldot - beta Q_L (A_p / V_A + A_a / V_B)`` increases with ``x``)."""
    VA, VB = chamber_volumes(row, length)
    Ap, Aa, beta = row[P_AP], row[P_AA], row[P_BETA]
    cA, cB = beta * Ap / VA, beta * Aa / VB
    need = target + (cA * Ap + cB * Aa) * rate + (cA + cB) * row[P_CL] * (pA - pB)
    lo, hi = -1.0, 1.0
    qa, qb, _, _ = valve_flows(row, hi, pA, pB, 0)
    if cA * qa - cB * qb <= need:
        return hi
    qa, qb, _, _ = valve_flows(row, lo, pA, pB, 0)
    if cA * qa - cB * qb >= need:
        return lo
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        qa, qb, _, _ = valve_flows(row, mid, pA, pB, 0)
        if cA * qa - cB * qb < need:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


@_jit
def force_commands(
    params: np.ndarray,
    forces: np.ndarray,
    measured: np.ndarray,
    lengths: np.ndarray,
    pressures: np.ndarray,
    rates: np.ndarray,
    integral: np.ndarray,
    dt: float,
    bandwidth: float,
    integral_bandwidth: float,
    integral_max: float,
    out: np.ndarray,
) -> None:
    """Per-leg force loops: the force rate ``fdot_ref = w_f (e + w_i int e)``, ``e = f_d - f_m`` (set-points
    ``forces`` and measured forces ``measured`` (4,) [N]), turned into the spool that gives it at the
    measured pressures (4, 2) [Pa], lengths (4,) [m] and leg rates ``rates`` (4,) [m/s] (the
    load-flow feed-forward) by :func:`spool_for_force_rate`; ``integral`` (4,) [N s] updated in place
    (clipped to ``+-integral_max``, held while the spool saturates in the error's direction:
    anti-windup); ``out`` (4,) the commands [1] in ``[-1, 1]``."""
    for i in range(4):
        r = params[i]
        err = forces[i] - measured[i]
        trial = min(max(integral[i] + err * dt, -integral_max), integral_max)
        target = bandwidth * (err + integral_bandwidth * trial)
        x = spool_for_force_rate(r, lengths[i], pressures[i, 0], pressures[i, 1], rates[i], target)
        if abs(x) < 1.0 or err * x < 0:
            integral[i] = trial
        out[i] = x


class NominalLeg:
    """Shared per-leg hydraulics knowledge of the controllers (nominal model)."""

    def __init__(self, leg: HydraulicLeg) -> None:
        self.leg = leg
        self.row = leg.row()
        self.Ap, self.Aa = self.row[P_AP], self.row[P_AA]
        self.ps, self.pt, self.K = self.row[P_PS], self.row[P_PT], self.row[P_KV]
        w = 2 * math.pi * leg.valve_bandwidth
        #: effective delay of the spool [s]: 2 zeta / w (second order) or 1 / w (first order)
        self.lag = 2 * leg.valve_damping / w if leg.valve_order == 2 else 1.0 / w

    def spool_for_flow(self, q: float, pA: float, pB: float) -> float:
        """Spool position passing the flow ``q`` [m^3/s] into chamber A (q > 0) or out of it
        (q < 0: into B ``q A_a / A_p``), inverting the orifice law at the measured drops."""
        if q >= 0:
            return q / (self.K * math.sqrt(max(self.ps - pA, _MIN_DP)))
        return q * (self.Aa / self.Ap) / (self.K * math.sqrt(max(self.ps - pB, _MIN_DP)))

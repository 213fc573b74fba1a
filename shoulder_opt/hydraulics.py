"""Hydraulic dynamics of the four legs: servo valve, two chambers, friction (Merritt's model).

Each leg is a differential cylinder (:class:`~shoulder_opt.actuators.HydraulicCylinder`: piston
area ``A_p``, annulus area ``A_a``, supply ``p_s``, tank ``p_t``, rated valve flow ``Q_n``) fed by a
four-way servo valve. Piston position ``x = l - closed_length`` (``0 <= x <= stroke``), leg rate
``xdot = ldot``. State per leg: chamber pressures ``p_A`` (piston side), ``p_B`` (rod side) [Pa],
spool position ``x_v`` (normalised, ``-1..1``) and spool velocity [1/s].

* Chamber volumes ``V_A = V_A0 + A_p x``, ``V_B = V_B0 + A_a (stroke - x)`` (dead volumes of the
  ports and hoses ``V_A0``, ``V_B0``).
* Pressure continuity (effective bulk modulus ``beta_e``):
  ``dp_A/dt = beta_e / V_A (Q_A - A_p xdot - Q_L)``, ``dp_B/dt = beta_e / V_B (Q_B + A_a xdot + Q_L)``.
* Internal leakage ``Q_L = C_L (p_A - p_B)`` from A to B.
* Valve (critically lapped plus a small ``underlap`` that sets the null pressures and the null
  leakage): land openings ``PA = max(0, x_v + u0)``, ``AT = max(0, u0 - x_v)``, ``PB = AT``,
  ``BT = PA``; orifice flow ``Q = K_v o phi(dp)`` with ``phi(dp) = dp (dp^2 + dp_tr^2)^(-1/4)``
  (``= sign(dp) sqrt(|dp|)`` for ``|dp| >> dp_tr``; a laminar transition keeps the flow smooth
  at ``dp = 0``), ``K_v = Q_n / sqrt(dp_n)`` sized from the rated flow at the rated pressure drop
  per land. ``Q_A = K_v (PA phi(p_s - p_A) - AT phi(p_A - p_t))``, ``Q_B`` likewise with PB, BT.
* Spool dynamics: first order ``x_v' = w_v (u - x_v)`` or second order
  ``x_v'' = w_v^2 (u - x_v) - 2 zeta w_v x_v'``; command ``u`` and spool clipped to ``[-1, 1]``.
* Output force ``f = p_A A_p - p_B A_a - b xdot - F_c tanh(xdot / v_c)`` (viscous plus smoothed
  Coulomb friction) [N], push positive.
* Pressures are bounded physically: not below ``min_pressure`` (vapour / gas release: the fluid
  column breaks instead of pulling), not above ``relief_pressure`` (the relief valve). The record
  flags cavitation (a chamber at or below tank pressure) and relief (above supply).

Integration (:func:`advance_legs`): ``substeps`` sub-steps per call, the leg rate held constant
over the call and the piston position moving with it; the pressures by a linearly implicit Euler
step (the diagonal of the Jacobian of the continuity equations implicit: the orifice terms are
stiff where ``dp`` is small), the spool exactly (first order) or semi-implicitly (second order).
Halving the sub-step changes the result by less than the stated tolerance (tests and
``docs/physical_plant.md``).

Default numbers are ILLUSTRATIVE (a small industrial servo cylinder: 1 GPa effective bulk modulus
with hoses, 20 cm^3 dead volume per side, 250 Hz valve, 3.5 MPa rated drop per land).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numba
import numpy as np

from shoulder_opt._validation import as_finite_scalar, coerce_real_fields
from shoulder_opt.actuators import N_LEGS, HydraulicCylinder
from shoulder_opt.errors import GeometryError

#: the public, checked surface: the leg's parameters and the fault codes. The numba kernels below
#: (leg_forces, advance_legs, orifice, valve_flows, spool_step, spool_means, chamber_volumes,
#: chamber_energy) are the plant's inner loop, called tens of thousands of times per simulated
#: second: they do not check their arguments (float64 arrays of the shapes in their docstrings, as
#: :class:`~shoulder_opt.simulation.physical_plant.PhysicalPlant` builds them) and are not exported.
__all__ = ["FAULT_LEAKING", "FAULT_LIMP", "FAULT_NONE", "FAULT_SPOOL_STUCK", "HydraulicLeg"]

_jit = numba.njit(cache=True, nogil=True, error_model="numpy", fastmath=False)

#: per-leg fault codes of :func:`advance_legs`
FAULT_NONE, FAULT_LIMP, FAULT_LEAKING, FAULT_SPOOL_STUCK = 0, 1, 2, 3

# layout of one leg's parameter row (HydraulicLeg.row)
(
    P_AP,
    P_AA,
    P_PS,
    P_PT,
    P_KV,
    P_DPTR,
    P_U0,
    P_WV,
    P_ZETA,
    P_ORDER,
    P_BETA,
    P_VA0,
    P_VB0,
    P_STROKE,
    P_L0,
    P_CL,
    P_B,
    P_FC,
    P_VC,
    P_PMIN,
    P_PRELIEF,
    P_KBURST,
    P_CLFAULT,
    N_PARAMS,
) = range(24)

# layout of the state rows: p_A, p_B, x_v, x_v'
S_PA, S_PB, S_XV, S_VV = range(4)


@dataclass(frozen=True)
class HydraulicLeg:
    """Parameters of one leg's hydraulics (validated, frozen). SI units.

    Attributes:
        cylinder: areas, supply / tank pressure and rated flow (:class:`HydraulicCylinder`).
        closed_length: leg length at piston position 0 [m] (default 0.15 = the default stroke_min).
        stroke: piston stroke [m] (default 0.25 = stroke_max - stroke_min of the default geometry).
        dead_volume_piston, dead_volume_rod: ``V_A0``, ``V_B0`` [m^3] (> 0, default 2e-5 each).
        bulk_modulus: effective ``beta_e`` [Pa] (> 0, default 1e9: oil with hoses and some air).
        rated_pressure_drop: ``dp_n`` per land at which the valve passes ``rated_flow`` [Pa] (default 3.5e6).
        transition_pressure: ``dp_tr`` of the orifice law's laminar transition [Pa] (> 0, default 1e4).
        underlap: valve underlap ``u0`` [1 of full spool stroke] (>= 0, default 0.01).
        valve_bandwidth: spool bandwidth [Hz] (> 0, default 250: a high-response servo valve; with
            100 Hz the default cascade gains are unstable, docs/physical_plant.md).
        valve_damping: spool damping ratio ``zeta`` [1] (second order; > 0, default 0.7).
        valve_order: 1 or 2 (default 2).
        leakage: internal leakage coefficient ``C_L`` [m^3/(s Pa)] (>= 0, default 1e-13).
        viscous_friction: ``b`` [N s/m] (>= 0, default 200).
        coulomb_friction: ``F_c`` [N] (>= 0, default 20).
        coulomb_velocity: ``v_c`` of the tanh smoothing [m/s] (> 0, default 1e-3).
        min_pressure: lowest chamber pressure (vapour / gas release) [Pa] (0 <= p < tank; default 0).
        relief_pressure: relief valve setting [Pa] (> supply; default 1.2 supply).
        burst_flow_factor: a burst hose / open valve (fault ``limp``) connects both chambers to tank
            through ``burst_flow_factor K_v`` [1] (> 0, default 10).
        fault_leakage: ``C_L`` of a leaking cylinder (fault ``leaking``) [m^3/(s Pa)] (default 2e-11:
            about 8 L/min at 7 MPa).
    """

    cylinder: HydraulicCylinder = field(default_factory=HydraulicCylinder)
    closed_length: float = 0.15
    stroke: float = 0.25
    dead_volume_piston: float = 2.0e-5
    dead_volume_rod: float = 2.0e-5
    bulk_modulus: float = 1.0e9
    rated_pressure_drop: float = 3.5e6
    transition_pressure: float = 1.0e4
    underlap: float = 0.01
    valve_bandwidth: float = 250.0
    valve_damping: float = 0.7
    valve_order: int = 2
    leakage: float = 1.0e-13
    viscous_friction: float = 200.0
    coulomb_friction: float = 20.0
    coulomb_velocity: float = 1.0e-3
    min_pressure: float = 0.0
    relief_pressure: float | None = None
    burst_flow_factor: float = 10.0
    fault_leakage: float = 2.0e-11

    def __post_init__(self) -> None:
        if not isinstance(self.cylinder, HydraulicCylinder):
            raise GeometryError(
                f"HydraulicLeg.cylinder must be a HydraulicCylinder, got {type(self.cylinder).__name__}"
            )
        if self.valve_order not in (1, 2) or isinstance(self.valve_order, bool):
            raise GeometryError(f"HydraulicLeg.valve_order must be 1 or 2, got {self.valve_order!r}")
        if self.relief_pressure is None:
            object.__setattr__(self, "relief_pressure", 1.2 * self.cylinder.supply_pressure)
        names = (
            "closed_length",
            "stroke",
            "dead_volume_piston",
            "dead_volume_rod",
            "bulk_modulus",
            "rated_pressure_drop",
            "transition_pressure",
            "underlap",
            "valve_bandwidth",
            "valve_damping",
            "leakage",
            "viscous_friction",
            "coulomb_friction",
            "coulomb_velocity",
            "min_pressure",
            "relief_pressure",
            "burst_flow_factor",
            "fault_leakage",
        )
        coerce_real_fields(self, names, GeometryError)
        units = {
            "closed_length": "m",
            "stroke": "m",
            "dead_volume_piston": "m^3",
            "dead_volume_rod": "m^3",
            "bulk_modulus": "Pa",
            "rated_pressure_drop": "Pa",
            "transition_pressure": "Pa",
            "valve_bandwidth": "Hz",
            "valve_damping": "1",
            "coulomb_velocity": "m/s",
            "burst_flow_factor": "1",
        }
        for name, unit in units.items():
            if not getattr(self, name) > 0:
                raise GeometryError(f"HydraulicLeg.{name} must be > 0 [{unit}], got {getattr(self, name)}")
        nonneg = {
            "underlap": "1",
            "leakage": "m^3/(s Pa)",
            "viscous_friction": "N s/m",
            "coulomb_friction": "N",
            "fault_leakage": "m^3/(s Pa)",
        }
        for name, unit in nonneg.items():
            if getattr(self, name) < 0:
                raise GeometryError(f"HydraulicLeg.{name} must be >= 0 [{unit}], got {getattr(self, name)}")
        c = self.cylinder
        if not 0 <= self.min_pressure <= c.tank_pressure:
            raise GeometryError(
                f"HydraulicLeg.min_pressure must satisfy 0 <= min_pressure <= tank pressure {c.tank_pressure} [Pa], "
                f"got {self.min_pressure}"
            )
        relief = self.relief_pressure  # a float after coerce_real_fields
        if relief is None or not relief > c.supply_pressure:
            raise GeometryError(
                f"HydraulicLeg.relief_pressure must exceed the supply pressure {c.supply_pressure} [Pa], "
                f"got {self.relief_pressure}"
            )

    # ----------------------------------------------------------- derived
    @property
    def valve_coefficient(self) -> float:
        """``K_v = Q_n / sqrt(dp_n)`` [m^3/(s Pa^0.5)]."""
        return self.cylinder.rated_flow / math.sqrt(self.rated_pressure_drop)

    def volumes(self, length: float) -> tuple[float, float]:
        """Chamber volumes ``(V_A, V_B)`` [m^3] at leg length ``length`` [m] (piston clipped to the stroke)."""
        return chamber_volumes(self.row(), as_finite_scalar(length, "length", "m", GeometryError))

    def null_pressures(self) -> tuple[float, float]:
        """Chamber pressures ``(p_A, p_B)`` [Pa] at rest with the spool centred (flows into each
        chamber zero: ``phi(p_s - p) = phi(p - p_t)``, i.e. ``p = (p_s + p_t) / 2``, leakage neglected)."""
        c = self.cylinder
        p = 0.5 * (c.supply_pressure + c.tank_pressure)
        return p, p

    def row(self) -> np.ndarray:
        """The parameter row of :func:`advance_legs` (shape ``(N_PARAMS,)``; internal layout)."""
        c = self.cylinder
        r = np.zeros(N_PARAMS)
        r[P_AP], r[P_AA], r[P_PS], r[P_PT] = c.piston_area, c.annulus_area, c.supply_pressure, c.tank_pressure
        r[P_KV], r[P_DPTR], r[P_U0] = self.valve_coefficient, self.transition_pressure, self.underlap
        r[P_WV], r[P_ZETA], r[P_ORDER] = 2 * math.pi * self.valve_bandwidth, self.valve_damping, self.valve_order
        r[P_BETA], r[P_VA0], r[P_VB0] = self.bulk_modulus, self.dead_volume_piston, self.dead_volume_rod
        r[P_STROKE], r[P_L0], r[P_CL] = self.stroke, self.closed_length, self.leakage
        r[P_B], r[P_FC], r[P_VC] = self.viscous_friction, self.coulomb_friction, self.coulomb_velocity
        r[P_PMIN], r[P_PRELIEF] = self.min_pressure, self.relief_pressure
        r[P_KBURST] = self.burst_flow_factor * self.valve_coefficient
        r[P_CLFAULT] = self.fault_leakage
        return r

    def parameter_table(self) -> np.ndarray:
        """Rows for the four legs, shape (4, N_PARAMS) (the same leg four times)."""
        return np.ascontiguousarray(np.tile(self.row(), (N_LEGS, 1)))

    def initial_state(self) -> np.ndarray:
        """State (4, 4) of four legs at rest: null pressures, spool centred."""
        s = np.zeros((N_LEGS, 4))
        s[:, S_PA], s[:, S_PB] = self.null_pressures()
        return s


# ----------------------------------------------------------------- kernels
@_jit
def orifice(dp: float, transition: float) -> float:
    """``phi(dp) = dp (dp^2 + dp_tr^2)^(-1/4)`` [Pa^0.5]: ``sign(dp) sqrt(|dp|)`` away from 0."""
    return dp / math.sqrt(math.sqrt(dp * dp + transition * transition))


@_jit
def _orifice_slope(dp: float, transition: float) -> float:
    """``d phi / d dp`` (> 0)."""
    s = dp * dp + transition * transition
    return (0.5 * dp * dp + transition * transition) / (s * math.sqrt(math.sqrt(s)))


@_jit
def valve_flows(row: np.ndarray, xv: float, pA: float, pB: float, fault: int) -> tuple[float, float, float, float]:
    """Valve flows into the chambers and their pressure derivatives:
    ``(Q_A, Q_B, dQ_A/dp_A, dQ_B/dp_B)`` [m^3/s, m^3/(s Pa)] for spool ``xv`` [1] and pressures [Pa]
    (a ``limp`` fault adds the burst orifices to tank)."""
    ps, pt, K, tr, u0 = row[P_PS], row[P_PT], row[P_KV], row[P_DPTR], row[P_U0]
    o_pa = max(0.0, xv + u0)
    o_at = max(0.0, u0 - xv)
    qa = K * (o_pa * orifice(ps - pA, tr) - o_at * orifice(pA - pt, tr))
    qb = K * (o_at * orifice(ps - pB, tr) - o_pa * orifice(pB - pt, tr))
    dqa = -K * (o_pa * _orifice_slope(ps - pA, tr) + o_at * _orifice_slope(pA - pt, tr))
    dqb = -K * (o_at * _orifice_slope(ps - pB, tr) + o_pa * _orifice_slope(pB - pt, tr))
    if fault == 1:  # limp: both chambers to tank through the burst hose / open valve
        kb = row[P_KBURST]
        qa -= kb * orifice(pA - pt, tr)
        qb -= kb * orifice(pB - pt, tr)
        dqa -= kb * _orifice_slope(pA - pt, tr)
        dqb -= kb * _orifice_slope(pB - pt, tr)
    return qa, qb, dqa, dqb


@_jit
def _supply_flow(row: np.ndarray, xv: float, pA: float, pB: float) -> float:
    """Flow drawn from the supply line [m^3/s] (through the PA and PB lands)."""
    ps, K, tr, u0 = row[P_PS], row[P_KV], row[P_DPTR], row[P_U0]
    return K * (max(0.0, xv + u0) * orifice(ps - pA, tr) + max(0.0, u0 - xv) * orifice(ps - pB, tr))


@_jit
def leg_forces(params: np.ndarray, state: np.ndarray, rates: np.ndarray, out: np.ndarray) -> None:
    """Cylinder forces ``f = p_A A_p - p_B A_a - b xdot - F_c tanh(xdot / v_c)`` of the four legs
    into ``out`` (4,) [N]; params (4, N_PARAMS), state (4, 4), rates (4,) [m/s]."""
    for i in range(params.shape[0]):
        r = params[i]
        v = rates[i]
        out[i] = state[i, S_PA] * r[P_AP] - state[i, S_PB] * r[P_AA] - r[P_B] * v - r[P_FC] * math.tanh(v / r[P_VC])


@_jit
def spool_step(row: np.ndarray, command: float, xv: float, vv: float, h: float) -> tuple[float, float]:
    """One step ``h`` [s] of the spool model of parameter row ``row``: ``(x_v, x_v')`` [1, 1/s] after
    it from ``(xv, vv)`` under the command ``command`` [1] in ``[-1, 1]`` (first order exactly,
    second order semi-implicitly: the damping implicit, stable for any ``h``; clipped to the stops)."""
    wv, zeta = row[P_WV], row[P_ZETA]
    if row[P_ORDER] == 1:
        xv = command + (xv - command) * math.exp(-wv * h)
        vv = 0.0
    else:
        vv = (vv + h * wv * wv * (command - xv)) / (1.0 + 2.0 * zeta * wv * h + h * h * wv * wv)
        xv += h * vv
    if xv > 1.0:
        xv, vv = 1.0, 0.0
    elif xv < -1.0:
        xv, vv = -1.0, 0.0
    return xv, vv


@_jit
def spool_means(
    params: np.ndarray, command: np.ndarray, spools: np.ndarray, duration: float, substeps: int, out: np.ndarray
) -> None:
    """The spool model of the legs over ``duration`` [s] (``substeps`` steps of :func:`spool_step`)
    under the held commands (4,) [1]: ``spools`` (4, 2) ``(x_v, x_v')`` advanced in place, ``out``
    (4,) [1] the spools' means over the interval (what the valve's flow sees)."""
    h = duration / substeps
    for i in range(params.shape[0]):
        u = min(1.0, max(-1.0, command[i]))
        xv, vv = spools[i, 0], spools[i, 1]
        acc = 0.0
        for _ in range(substeps):  # the flow of a sub-step sees the spool at its end (advance_legs)
            xv, vv = spool_step(params[i], u, xv, vv, h)
            acc += xv
        spools[i, 0], spools[i, 1] = xv, vv
        out[i] = acc / substeps


@_jit
def advance_legs(
    params: np.ndarray,
    state: np.ndarray,
    command: np.ndarray,
    lengths: np.ndarray,
    rates: np.ndarray,
    duration: float,
    substeps: int,
    faults: np.ndarray,
    flags: np.ndarray,
    supply_energy: np.ndarray,
) -> None:
    """Advance the hydraulics of the legs over ``duration`` [s] in ``substeps`` sub-steps.

    Args:
        params: (4, N_PARAMS) rows of :meth:`HydraulicLeg.row`.
        state: (4, 4) ``p_A, p_B, x_v, x_v'`` per leg, updated in place.
        command: valve commands ``u`` (4,) [1] (clipped to [-1, 1]).
        lengths: leg lengths at the start (4,) [m]; rates: leg rates held over the call (4,) [m/s].
        faults: (4,) int fault codes (``FAULT_*``).
        flags: (4, 2) int, OR-ed in place: ``[:, 0]`` cavitation (a chamber at or below tank
            pressure), ``[:, 1]`` relief (a chamber above supply).
        supply_energy: (4,) [J], incremented by ``p_s Q_supply h`` (hydraulic energy from supply).
    """
    h = duration / substeps
    for i in range(params.shape[0]):
        r = params[i]
        Ap, Aa, beta = r[P_AP], r[P_AA], r[P_BETA]
        ps, pt, pmin, prel = r[P_PS], r[P_PT], r[P_PMIN], r[P_PRELIEF]
        fault = faults[i]
        CL = r[P_CLFAULT] if fault == 2 else r[P_CL]
        u = min(1.0, max(-1.0, command[i]))
        v = rates[i]
        pA, pB, xv, vv = state[i, 0], state[i, 1], state[i, 2], state[i, 3]
        x0 = lengths[i] - r[P_L0]
        for k in range(substeps):
            if fault != 3:
                xv, vv = spool_step(r, u, xv, vv, h)
            # chambers at the sub-step midpoint
            x = min(max(x0 + v * (k + 0.5) * h, 0.0), r[P_STROKE])
            VA = r[P_VA0] + Ap * x
            VB = r[P_VB0] + Aa * (r[P_STROKE] - x)
            qa, qb, dqa, dqb = valve_flows(r, xv, pA, pB, fault)
            ql = CL * (pA - pB)
            fa = beta / VA * (qa - Ap * v - ql)
            fb = beta / VB * (qb + Aa * v + ql)
            ja = beta / VA * (dqa - CL)
            jb = beta / VB * (dqb - CL)
            supply_energy[i] += ps * _supply_flow(r, xv, pA, pB) * h
            pA = pA + h * fa / (1.0 - h * ja)
            pB = pB + h * fb / (1.0 - h * jb)
            pA = min(max(pA, pmin), prel)
            pB = min(max(pB, pmin), prel)
            if pA <= pt or pB <= pt:
                flags[i, 0] = 1
            if pA > ps or pB > ps:
                flags[i, 1] = 1
        state[i, 0], state[i, 1], state[i, 2], state[i, 3] = pA, pB, xv, vv


@_jit
def chamber_volumes(row: np.ndarray, length: float) -> tuple[float, float]:
    """Chamber volumes ``(V_A, V_B)`` [m^3] of a leg (parameter row) at length ``length`` [m]
    (piston clipped to the stroke)."""
    x = min(max(length - row[P_L0], 0.0), row[P_STROKE])
    return row[P_VA0] + row[P_AP] * x, row[P_VB0] + row[P_AA] * (row[P_STROKE] - x)


@_jit
def chamber_energy(params: np.ndarray, state: np.ndarray, lengths: np.ndarray) -> float:
    """Stored energy of the trapped fluid, ``sum -V (p + beta_e)`` over the eight chambers [J]
    (up to a constant per trapped fluid mass: ``dE = -p dV`` along ``dp = -beta_e dV / V``);
    with the valves closed and no leakage, its change plus the mechanical energy's is the work
    lost to friction (never positive)."""
    e = 0.0
    for i in range(params.shape[0]):
        VA, VB = chamber_volumes(params[i], lengths[i])
        e -= VA * (state[i, 0] + params[i, P_BETA]) + VB * (state[i, 1] + params[i, P_BETA])
    return e

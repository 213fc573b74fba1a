"""Leg hydraulics against closed forms: orifice law, steady flow, blocked-chamber pressure rise,
leakage decay, energy with closed valves, step-halving convergence, parameter validation."""

import math

import numpy as np
import pytest

from shoulder_opt.actuators import HydraulicCylinder
from shoulder_opt.errors import GeometryError, ShoulderOptError
from shoulder_opt.hydraulics import (
    FAULT_LIMP,
    FAULT_NONE,
    HydraulicLeg,
    advance_legs,
    chamber_energy,
    leg_forces,
    orifice,
    valve_flows,
)

LEG = HydraulicLeg()
L_MID = 0.15 + 0.125  # piston at mid stroke


def run(leg, state, u, lengths, rates, duration, substeps, faults=None):
    P = leg.parameter_table()
    flags = np.zeros((4, 2), dtype=np.int64)
    energy = np.zeros(4)
    f = np.zeros(4, dtype=np.int64) if faults is None else np.asarray(faults, dtype=np.int64)
    advance_legs(
        P,
        state,
        np.asarray(u, float),
        np.asarray(lengths, float),
        np.asarray(rates, float),
        duration,
        substeps,
        f,
        flags,
        energy,
    )
    return flags, energy


def test_orifice_law():
    K = LEG.valve_coefficient
    assert math.isclose(K, LEG.cylinder.rated_flow / math.sqrt(LEG.rated_pressure_drop))
    row = LEG.row()
    ps, pt, u0 = LEG.cylinder.supply_pressure, LEG.cylinder.tank_pressure, LEG.underlap
    tr = LEG.transition_pressure
    for xv in (0.3, 0.7, 1.0):
        for pA, pB in ((1e6, 5e6), (3e6, 2e6), (5.5e6, 0.8e6)):
            qa, qb, _, _ = valve_flows(row, xv, pA, pB, FAULT_NONE)
            # PA and BT open by xv + u0; AT and PB closed (xv > u0): Q = K o sqrt(dp), up to the
            # laminar transition's relative deviation 1 - (1 + (dp_tr/dp)^2)^(-1/4) <= (dp_tr/dp)^2 / 4
            for q, dp, sign in ((qa, ps - pA, 1.0), (qb, pB - pt, -1.0)):
                assert q == pytest.approx(sign * K * (xv + u0) * math.sqrt(dp), rel=0.25 * (tr / dp) ** 2 + 1e-14)
    # rated flow at rated drop, full opening, no underlap
    row0 = HydraulicLeg(underlap=0.0).row()
    qa, _, _, _ = valve_flows(row0, 1.0, ps - LEG.rated_pressure_drop, pt + 1e6, FAULT_NONE)
    assert qa == pytest.approx(LEG.cylinder.rated_flow, rel=0.25 * (tr / LEG.rated_pressure_drop) ** 2 + 1e-14)
    # the laminar transition: smooth and odd through zero
    assert orifice(0.0, 1e4) == 0.0 and orifice(-2e6, 1e4) == -orifice(2e6, 1e4)


def test_steady_flow_equals_piston_displacement():
    """Constant spool and piston velocity: the pressures settle where Q_A = A_p v and Q_B = -A_a v."""
    v = 0.05
    s = LEG.initial_state()
    u = np.full(4, 0.4)
    L = np.full(4, 0.20)
    t_end, dt = 0.3, 1e-4
    for _ in range(int(t_end / dt)):
        run(LEG, s, u, L, np.full(4, v), dt, 2)
        L += v * dt
    qa, qb, _, _ = valve_flows(LEG.row(), s[0, 2], s[0, 0], s[0, 1], FAULT_NONE)
    ql = LEG.leakage * (s[0, 0] - s[0, 1])
    c = LEG.cylinder
    assert qa - ql == pytest.approx(c.piston_area * v, rel=1e-3)
    assert qb + ql == pytest.approx(-c.annulus_area * v, rel=1e-3)


def test_blocked_chamber_pressure_rise_rate():
    """Piston blocked: dp_A/dt = beta Q_A / V_A, dp_B/dt = beta Q_B / V_B (no leakage, spool settled)."""
    leg = HydraulicLeg(leakage=0.0, valve_order=1)
    s = leg.initial_state()
    s[:, 0], s[:, 1], s[:, 2] = 2e6, 4e6, 0.2  # spool already at the command
    u = np.full(4, 0.2)
    qa, qb, _, _ = valve_flows(leg.row(), 0.2, 2e6, 4e6, FAULT_NONE)
    VA, VB = leg.volumes(L_MID)
    h = 1e-7
    p0 = s[0, :2].copy()
    run(leg, s, u, np.full(4, L_MID), np.zeros(4), h, 1)
    rate = (s[0, :2] - p0) / h
    assert rate[0] == pytest.approx(leg.bulk_modulus * qa / VA, rel=1e-4)
    assert rate[1] == pytest.approx(leg.bulk_modulus * qb / VB, rel=1e-4)


def test_leakage_decay_is_exponential():
    """Valves closed (no underlap), piston blocked: p_A - p_B decays like exp(-beta C_L (1/V_A + 1/V_B) t)."""
    C = 1e-12
    leg = HydraulicLeg(leakage=C, underlap=0.0)
    s = leg.initial_state()
    s[:, 0], s[:, 1], s[:, 2:] = 5e6, 1e6, 0.0
    VA, VB = leg.volumes(L_MID)
    rate = leg.bulk_modulus * C * (1 / VA + 1 / VB)
    T = 1.0 / rate
    balance = []
    for n in (4000, 8000):
        s[:, 0], s[:, 1], s[:, 2:] = 5e6, 1e6, 0.0
        run(leg, s, np.zeros(4), np.full(4, L_MID), np.zeros(4), T, n)
        assert s[0, 0] - s[0, 1] == pytest.approx(4e6 * math.exp(-1.0), rel=1e-3)
        # what A loses B gains, V_A dp_A + V_B dp_B = 0, up to the first-order integration error
        balance.append(abs(VA * (s[0, 0] - 5e6) + VB * (s[0, 1] - 1e6)) / (VA * 4e6))
    assert balance[0] < 1e-4 and balance[1] < 0.6 * balance[0]


def simulate_mass(leg, m, T, dt, substeps, v0=0.3):
    """A mass on each piston, valves closed (no underlap, no leakage): hydraulic spring plus friction."""
    s = leg.initial_state()
    s[:, 2:] = 0.0
    L = np.full(4, L_MID)
    v = np.full(4, v0)
    P = leg.parameter_table()
    f = np.zeros(4)
    energies = []
    for _ in range(int(round(T / dt))):
        leg_forces(P, s, v, f)
        v = v + dt * f / m  # symplectic Euler: velocity first ...
        run(leg, s, np.zeros(4), L, v, dt, substeps)  # ... then pressures and position with it
        L = L + v * dt
        energies.append(0.5 * m * v[0] ** 2 + chamber_energy(P[:1], s[:1], L[:1]))
    return np.array(energies), L[0], v[0]


def test_no_energy_gain_with_closed_valves():
    leg = HydraulicLeg(underlap=0.0, leakage=0.0, viscous_friction=50.0, coulomb_friction=5.0)
    s = leg.initial_state()
    # equilibrium: net force zero when the mass is at rest -> start at the null pressures balanced
    e, _, _ = simulate_mass(leg, 20.0, 0.2, 1e-5, 1)
    assert np.all(np.diff(e) <= 1e-9 * abs(e[0]))  # never gains (relative to the stored energy)
    assert e[-1] < e[0] - 0.1  # and friction does take energy out
    del s


def test_step_halving_converges():
    """Valve step while the piston moves: halving the sub-step changes the pressures by < 1 kPa,
    and the change shrinks (or is already at round-off, < 1 Pa)."""
    out = []
    for n in (1, 2, 4):
        s = LEG.initial_state()
        L = np.full(4, 0.2)
        for k in range(200):  # 50 ms at 0.25 ms
            u = np.full(4, 0.5 if k > 20 else 0.0)
            run(LEG, s, u, L, np.full(4, 0.02), 2.5e-4, n)
            L += 0.02 * 2.5e-4
        out.append(s[0, :2].copy())
    d1 = np.abs(out[1] - out[0]).max()
    d2 = np.abs(out[2] - out[1]).max()
    assert d2 < 1e3 and (d2 < 0.75 * d1 or d1 < 1.0)


def test_flags_and_limp_fault():
    s = LEG.initial_state()
    # pull the piston out fast with the valve closed: chamber A empties -> cavitation flag
    flags, _ = run(LEG, s, np.zeros(4), np.full(4, L_MID), np.full(4, 0.3), 0.02, 80)
    assert flags[:, 0].all()
    s = LEG.initial_state()
    flags, _ = run(LEG, s, np.zeros(4), np.full(4, L_MID), np.full(4, -0.3), 0.02, 80)
    assert flags[:, 1].all()  # pushed in against closed ports: above supply (relief)
    assert s[0, :2].max() <= LEG.relief_pressure
    s = LEG.initial_state()
    run(LEG, s, np.full(4, 0.5), np.full(4, L_MID), np.zeros(4), 0.05, 200, faults=[FAULT_LIMP, 0, 0, 0])
    f = np.zeros(4)
    leg_forces(LEG.parameter_table(), s, np.zeros(4), f)
    c = LEG.cylinder
    assert abs(f[0]) < 0.1 * abs(f[1])  # the burst leg cannot hold force
    assert s[0, 0] < c.tank_pressure + 0.05 * c.supply_pressure


@pytest.mark.parametrize(
    "kwargs",
    [
        {"bulk_modulus": -1e9},
        {"bulk_modulus": 0.0},
        {"dead_volume_piston": 0.0},
        {"valve_bandwidth": float("nan")},
        {"valve_order": 3},
        {"leakage": -1.0},
        {"relief_pressure": 5e6},
        {"min_pressure": 1e6},
        {"cylinder": "big"},
    ],
)
def test_bad_parameters_are_refused(kwargs):
    with pytest.raises(GeometryError):
        HydraulicLeg(**kwargs)


def test_volumes_need_a_finite_length():
    for bad in ("x", float("nan"), float("inf"), None):
        with pytest.raises(GeometryError, match="length"):
            HydraulicLeg().volumes(bad)
    va, vb = HydraulicLeg().volumes(0.3)
    assert va > 0 and vb > 0


def test_zero_area_is_refused():
    with pytest.raises(ShoulderOptError):
        HydraulicLeg(cylinder=HydraulicCylinder(bore_diameter=0.0))

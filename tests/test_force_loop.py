"""The cascade's per-leg force loop and monitor kernels against independent references: the spool
the force loop commands gives the requested force rate in the plant's hydraulics integrator; the
monitor's residuals equal their defining formulas. Seeded, no MuJoCo."""

import math

import numpy as np

from shoulder_opt.hydraulics import HydraulicLeg, advance_legs, chamber_volumes
from shoulder_opt.simulation.fault_monitor import LEAK_FIT_GAIN, implied_rates, monitor_residuals
from shoulder_opt.simulation.force_control import force_commands, spool_for_force_rate

LEG = HydraulicLeg()
PARAMS = LEG.parameter_table()
C = LEG.cylinder


def _force(state):
    return state[:, 0] * C.piston_area - state[:, 1] * C.annulus_area


def _plant_force_rate(spool, lengths, rates, pressures, h=1e-7):
    """Force rate [N/s] of the plant's own integrator (advance_legs) over a tiny step with the
    spool held at ``spool`` (command = spool, spool at rest) and the pistons moving at ``rates``."""
    state = np.zeros((4, 4))
    state[:, :2] = pressures
    state[:, 2] = spool
    f0 = _force(state)
    advance_legs(
        PARAMS, state, spool.copy(), lengths, rates, h, 1, np.zeros(4, dtype=np.int64),
        np.zeros((4, 2), dtype=np.int64), np.zeros(4),
    )  # fmt: skip
    assert np.allclose(state[:, 2], spool)  # the spool stayed where it was
    return (_force(state) - f0) / h


def _random_legs(rng):
    lengths = LEG.closed_length + rng.uniform(0.02, 0.98, 4) * LEG.stroke
    pressures = rng.uniform(1.0e6, 6.0e6, (4, 2))
    rates = rng.uniform(-0.15, 0.15, 4)
    return lengths, pressures, rates


def test_spool_for_force_rate_gives_the_requested_force_rate_in_the_plant():
    rng = np.random.default_rng(14)
    for _ in range(40):
        lengths, pressures, rates = _random_legs(rng)
        target = rng.uniform(-3e5, 3e5, 4)  # well inside what the valve can do at these pressures
        spool = np.array(
            [
                spool_for_force_rate(PARAMS[i], lengths[i], pressures[i, 0], pressures[i, 1], rates[i], target[i])
                for i in range(4)
            ]
        )
        got = _plant_force_rate(spool, lengths, rates, pressures)
        assert np.all(np.abs(spool) < 1.0)
        np.testing.assert_allclose(got, target, rtol=1e-3, atol=50.0)  # 50 N/s of 3e5: the integrator's O(h)


def test_spool_for_force_rate_saturates_beyond_the_valve():
    rng = np.random.default_rng(15)
    lengths, pressures, rates = _random_legs(rng)
    for sign in (1.0, -1.0):
        spool = np.array(
            [
                spool_for_force_rate(PARAMS[i], lengths[i], pressures[i, 0], pressures[i, 1], rates[i], sign * 1e9)
                for i in range(4)
            ]
        )
        assert np.all(spool == sign)
        reach = _plant_force_rate(spool, lengths, rates, pressures)
        assert np.all(sign * reach < 1e9)  # the fully open valve cannot give the target


def test_force_commands_close_a_first_order_loop_and_hold_the_integral_when_saturated():
    """``fdot = w_f (e + w_i int e)`` in the plant's integrator; the integral does not grow while
    the spool is at its stop pushing the same way (anti-windup)."""
    rng = np.random.default_rng(16)
    lengths, pressures, rates = _random_legs(rng)
    measured = _force(np.c_[pressures, np.zeros((4, 2))])
    setpoint = measured + np.array([100.0, -200.0, 50.0, 0.0])
    integral, u = np.array([0.1, -0.2, 0.0, 0.3]), np.empty(4)
    dt, w_f, w_i = 1e-3, 250.0, 30.0
    force_commands(PARAMS, setpoint, measured, lengths, pressures, rates, integral, dt, w_f, w_i, 100.0, u)
    expected_int = np.array([0.1, -0.2, 0.0, 0.3]) + (setpoint - measured) * dt
    np.testing.assert_allclose(integral, expected_int)
    got = _plant_force_rate(u, lengths, rates, pressures)
    np.testing.assert_allclose(got, w_f * (setpoint - measured + w_i * expected_int), rtol=1e-3, atol=50.0)
    integral = np.full(4, 5.0)
    force_commands(PARAMS, measured + 1e6, measured, lengths, pressures, rates, integral, dt, 1e4, w_i, 100.0, u)
    assert np.all(u == 1.0) and np.all(integral == 5.0)


def test_monitor_residuals_match_their_formulas():
    rng = np.random.default_rng(17)
    dt, gain, low = 1e-3, 0.1, 0.15 * C.supply_pressure
    force_res, leak_res = rng.normal(0, 50, 4), rng.normal(0, 1e-6, 4)
    fit = np.column_stack([rng.normal(0, 1e-7, 4), rng.uniform(1e9, 1e11, 4)])  # (leak * dp, dp^2)
    c_min, q_min = 1e-12, 5e-7
    bias_step = 2e5
    seen = np.full((4, 5), -1.0)
    recorded = 0
    for k in range(5):
        t = 0.5 + k * dt
        lengths, pressures, rates = _random_legs(rng)
        pressures[1] = [0.4e6, 0.5e6]  # leg 1 near tank
        pressures[3] = [0.3e6, 0.9e6]  # leg 3 near tank too
        previous = pressures + rng.normal(0, 2e4, (4, 2))
        previous[2, 0] -= 3e5  # leg 2's piston-side reading steps by 0.3 MPa (a bias-like jump)
        spool = rng.uniform(-0.2, 0.2, 4)
        forces, measured = rng.uniform(0, 800, 4), rng.uniform(0, 800, 4)
        # reference from the definitions
        v, steps = np.empty((4, 2)), np.empty((4, 2))
        implied_rates(PARAMS, spool, pressures, previous, lengths, dt, v, steps)
        ref_force = force_res + gain * ((forces - measured) - force_res)
        leak = 0.5 * (C.piston_area * (v[:, 0] - rates) + C.annulus_area * (v[:, 1] - rates))
        ref_leak = leak_res + 0.02 * (leak - leak_res)
        dp = pressures[:, 0] - pressures[:, 1]
        ref_fit = fit + LEAK_FIT_GAIN * (np.column_stack([leak * dp, dp**2]) - fit)
        coefficient, flow = ref_fit[:, 0] / ref_fit[:, 1], ref_fit[:, 0] / np.sqrt(ref_fit[:, 1])
        flagged = np.flatnonzero((coefficient > c_min) & (flow > q_min))
        ref_fit_leg = int(flagged[np.argmax(flow[flagged])]) if flagged.size else -1
        short = np.where(pressures.max(axis=1) < low, ref_force, -np.inf)
        ref_jumps = pressures - previous
        ref_seen = seen.copy()
        for i in range(4):
            c = int(np.argmax(np.abs(ref_jumps[i])))
            size = abs(steps[i, c])
            jumped, other = abs(ref_jumps[i, c] - steps[i, c]), abs(ref_jumps[i, 1 - c])
            if size > bias_step and jumped < 0.35 * size and other < 0.35 * size:
                ref_seen[i] = [t, *steps[i], *ref_jumps[i]]
                recorded += 1
        # kernel
        implied, steps_k, jumps = np.empty((4, 2)), np.empty((4, 2)), np.empty((4, 2))
        prev = previous.copy()
        worst, worst_short, leak_leg, leak_value, fit_leg = monitor_residuals(
            PARAMS, spool, pressures, prev, lengths, rates, forces, measured, dt, gain, low, force_res, leak_res,
            fit, c_min, q_min, implied, steps_k, jumps, t, bias_step, seen,
        )  # fmt: skip
        np.testing.assert_allclose(force_res, ref_force)
        np.testing.assert_allclose(leak_res, ref_leak)
        np.testing.assert_allclose(implied, v)
        np.testing.assert_allclose(steps_k, steps)
        np.testing.assert_allclose(jumps, ref_jumps)
        np.testing.assert_array_equal(prev, pressures)
        assert worst == int(np.argmax(short)) and worst_short == short.max()
        assert leak_leg == int(np.argmax(np.abs(ref_leak))) and leak_value == ref_leak[leak_leg]
        np.testing.assert_allclose(fit, ref_fit)
        assert fit_leg == ref_fit_leg
        np.testing.assert_allclose(seen, ref_seen)
    assert recorded >= 1  # the recording branch ran (leg 2's step qualifies in some samples)


def test_force_rate_model_matches_the_continuity_equations():
    """The inversion's model (docstring of spool_for_force_rate) with the spool closed and no
    underlap flow: the force rate is the displacement term alone, ``-beta (A_p^2/V_A + A_a^2/V_B) ldot``
    (closed form, leakage off)."""
    leg = HydraulicLeg(underlap=0.0, leakage=0.0)
    row = leg.row()
    length, rate = 0.27, 0.05
    VA, VB = chamber_volumes(row, length)
    stiffness = leg.bulk_modulus * (C.piston_area**2 / VA + C.annulus_area**2 / VB)
    x = spool_for_force_rate(row, length, 3.5e6, 3.0e6, rate, -stiffness * rate)
    assert math.isclose(x, 0.0, abs_tol=1e-9)

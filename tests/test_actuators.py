"""Hydraulic cylinder and force-bound model against hand formulae."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from shoulder_opt.actuators import ForceBounds, HydraulicCylinder, as_force_bounds
from shoulder_opt.errors import AllocationError, GeometryError, ShoulderOptError


def test_default_cylinder_numbers_by_hand():
    c = HydraulicCylinder()
    Ap = math.pi * 0.025**2 / 4  # 4.9087e-4 m^2
    Aa = Ap - math.pi * 0.012**2 / 4
    assert c.piston_area == pytest.approx(4.908738521e-4, rel=1e-9)
    assert c.annulus_area == pytest.approx(Aa, rel=1e-12)
    # push = 7 MPa * Ap - 0.2 MPa * Aa, pull = 7 MPa * Aa - 0.2 MPa * Ap
    assert c.max_push_force == pytest.approx(7e6 * Ap - 0.2e6 * Aa, rel=1e-12)
    assert c.max_push_force == pytest.approx(3360.56, abs=0.01)
    assert c.max_pull_force == pytest.approx(2546.26, abs=0.01)
    fb = c.force_bounds
    np.testing.assert_allclose(fb.lower, -c.max_pull_force)
    np.testing.assert_allclose(fb.upper, c.max_push_force)
    q = 12e-3 / 60  # 12 L/min in m^3/s
    vb = c.velocity_bounds
    assert vb.upper == pytest.approx(q / Ap) and vb.upper == pytest.approx(0.40744, abs=1e-5)
    assert vb.lower == pytest.approx(-q / Aa) and vb.lower == pytest.approx(-0.52941, abs=1e-5)


@settings(max_examples=60, deadline=None)
@given(st.floats(-1.0, 1.0))
def test_chamber_pressures_reproduce_force_with_one_chamber_at_tank(x):
    c = HydraulicCylinder()
    f = x * (c.max_push_force if x > 0 else c.max_pull_force)
    pA, pB = c.chamber_pressures(f)
    assert c.force_from_pressures(pA, pB) == pytest.approx(f, abs=1e-6)
    assert min(pA, pB) == pytest.approx(c.tank_pressure)
    assert c.tank_pressure - 1e-6 <= pA <= c.supply_pressure + 1e-3
    assert c.tank_pressure - 1e-6 <= pB <= c.supply_pressure + 1e-3


def test_chamber_pressures_at_the_bounds_reach_supply_and_vectorise():
    c = HydraulicCylinder()
    pA, pB = c.chamber_pressures(np.array([c.max_push_force, -c.max_pull_force, 0.0]))
    np.testing.assert_allclose(pA[:2], [c.supply_pressure, c.tank_pressure])
    np.testing.assert_allclose(pB[:2], [c.tank_pressure, c.supply_pressure])
    # zero force: both chambers above tank cannot be; the piston side is at tank, rod side balances
    assert pA[2] == pytest.approx(c.tank_pressure) and pB[2] == pytest.approx(
        c.tank_pressure * c.piston_area / c.annulus_area
    )
    with pytest.raises(AllocationError, match="outside the cylinder bounds"):
        c.chamber_pressures(c.max_push_force * 1.01)
    with pytest.raises(AllocationError, match="finite"):
        c.chamber_pressures(float("nan"))


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(bore_diameter=0.0),
        dict(rod_diameter=0.03),
        dict(rod_diameter=-0.001),
        dict(tank_pressure=8e6),
        dict(rated_flow=0.0),
        dict(supply_pressure=float("nan")),
        dict(bore_diameter="a"),
        dict(rod_diameter=0.0249),
    ],
)
def test_bad_cylinder_parameters(kwargs):
    with pytest.raises(GeometryError):
        HydraulicCylinder(**kwargs)


def test_force_bounds_validation_and_broadcast():
    fb = ForceBounds(-100.0, [1.0, 2.0, 3.0, 4.0])
    assert fb.lower.shape == (4,) and fb.upper[3] == 4.0
    assert fb.contains([0, 0, 0, 0]) and not fb.contains([0, 0, 0, 5])
    assert fb.margin([0, 0, 0, 0]) == pytest.approx(1.0)
    with pytest.raises(AllocationError, match="leg 2: lower"):
        ForceBounds([0, 5, 0, 0], [1, 1, 1, 1])
    with pytest.raises(AllocationError, match="shape"):
        ForceBounds([0, 0, 0], 1.0)
    with pytest.raises(AllocationError, match="NaN"):
        ForceBounds(float("nan"), 1.0)
    with pytest.raises(AllocationError, match="finite"):
        ForceBounds(-np.inf, 1.0)
    with pytest.raises(ShoulderOptError):
        as_force_bounds("strong")
    b, cyl = as_force_bounds((-1.0, 2.0))
    assert cyl is None and b.upper[0] == 2.0
    b, cyl = as_force_bounds([HydraulicCylinder(), HydraulicCylinder(bore_diameter=0.03)] * 2)
    assert b.upper[1] > b.upper[0] and len(cyl) == 4

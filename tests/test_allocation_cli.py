"""The ``allocate`` sub-command."""

import argparse

import numpy as np

from shoulder_opt.allocation import AllocationSpec, ForceAllocator
from shoulder_opt.cli import allocation


def _run(argv, capsys):
    p = argparse.ArgumentParser()
    allocation.register(p.add_subparsers())
    args = p.parse_args(argv)
    code = args.func(args)
    return code, capsys.readouterr().out


def test_allocate_prints_forces_matching_the_library(capsys):
    code, out = _run(
        [
            "allocate",
            "--angles",
            "10",
            "-5",
            "20",
            "--torque",
            "5",
            "-3",
            "2",
            "--objective",
            "preload",
            "--preload",
            "200",
        ],
        capsys,
    )
    assert code == 0 and "status: optimal" in out
    res = ForceAllocator(spec=AllocationSpec(objective="preload", preload=200)).solve(
        np.radians([10, -5, 20]), np.array([5.0, -3.0, 2.0])
    )
    line = next(s for s in out.splitlines() if s.startswith("forces [N]"))
    printed = np.array(line.split("(")[1].split(")")[0].split(","), dtype=float)
    np.testing.assert_allclose(printed, res.forces, atol=0.006)
    assert "piston side [MPa]" in out and "rod side [MPa]" in out and "margin [N]" in out


def test_allocate_failed_leg_at_singular_pose_reports_it(capsys):
    code, out = _run(["allocate", "--angles", "0", "30", "30", "--torque", "5", "-3", "2", "--failed", "2"], capsys)
    assert code == 1 and "status: infeasible" in out and "near singular" in out


def _printed_forces(out):
    line = next(s for s in out.splitlines() if s.startswith("forces [N]"))
    return np.array(line.split("(")[1].split(")")[0].split(","), dtype=float)


def test_allocate_failed_legs_are_numbered_from_one(capsys):
    """``--failed 4`` removes the paper's leg 4, the library's leg 3: zero force there, and the
    three others still produce the torque through the rows of J^T that remain."""
    angles, torque = np.radians([10, -5, 20]), np.array([5.0, -3.0, 2.0])
    code, out = _run(["allocate", "--angles", "10", "-5", "20", "--torque", "5", "-3", "2", "--failed", "4"], capsys)
    assert code == 0 and "failed legs         4" in out
    f = _printed_forces(out)
    assert f[3] == 0.0 and np.all(np.abs(f[:3]) > 1.0)
    J = ForceAllocator().robot.jacobian(angles)
    np.testing.assert_allclose(J.T @ f, torque, atol=0.05)  # printed to 0.01 N

"""Bad input of the physical loop, the studies, the trajectories and the benchmark API: each case
is the package's own error naming what was wrong (before: raw TypeError / ValueError /
AttributeError, or an option silently dropped, or a wrong number), and the behaviours behind them
(the plant's clock, serial retries, a resumed campaign, another set's directory)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

pytest.importorskip("mujoco")

from shoulder_opt.bench.metrics import shgeom  # noqa: E402
from shoulder_opt.bench.problemset import BenchProblem, ProblemSet, load_problem_set, save_problem_set  # noqa: E402
from shoulder_opt.bench.suite import run_benchmark  # noqa: E402
from shoulder_opt.dynamics import PlatformDynamics  # noqa: E402
from shoulder_opt.errors import ShoulderOptError  # noqa: E402
from shoulder_opt.geometry import ShoulderGeometry  # noqa: E402
from shoulder_opt.hydraulics import HydraulicLeg  # noqa: E402
from shoulder_opt.kinematics import HydraulicShoulder  # noqa: E402
from shoulder_opt.qp import QuadraticProgram  # noqa: E402
from shoulder_opt.simulation.gains import CascadeGains, ServoGains  # noqa: E402
from shoulder_opt.simulation.mujoco_model import MujocoOptions, MujocoShoulder  # noqa: E402
from shoulder_opt.simulation.physical import PhysicalScenario, payload_body, run_physical  # noqa: E402
from shoulder_opt.simulation.physical_plant import ActuatorFault, PhysicalPlant  # noqa: E402
from shoulder_opt.simulation.pose_observer import PoseObserver  # noqa: E402
from shoulder_opt.studies.design import DesignBounds, evaluate_design, geometry_of, optimise_design  # noqa: E402
from shoulder_opt.studies.execution import TaskRunner  # noqa: E402
from shoulder_opt.studies.metrics import MetricSettings  # noqa: E402
from shoulder_opt.trajectories import (  # noqa: E402
    ConeTrajectory,
    CubicWaypointTrajectory,
    FigureEightTrajectory,
    MinimumJerkTrajectory,
    SampledTrajectory,
)

ROBOT = HydraulicShoulder()
FIG8 = FigureEightTrajectory(math.radians(20), 4.0)


@pytest.fixture(scope="module")
def plant():
    return PhysicalPlant(MujocoShoulder(ROBOT, PlatformDynamics()), initial_forces=[300.0] * 4)


def _raises(call, match):
    with pytest.raises(ShoulderOptError, match=match):
        call()


# ------------------------------------------------------------------ the plant's clock
@pytest.mark.parametrize("timestep", [2e-3, 3e-4, 7e-4])
def test_a_control_period_that_is_not_whole_physics_steps_is_refused(timestep):
    """With a 2 ms physics step a 1 ms control period ran 2 ms per sample (the plant ended at 0.1 s
    while the record said 0.05 s); 0.3 ms: 0.9 ms per sample. The reference and the metrics ran on
    another clock than the plant."""
    options = MujocoOptions(timestep=timestep)
    _raises(
        lambda: run_physical(PhysicalScenario(FIG8, 0.05), mujoco_options=options),
        r"control_dt must be a whole number .* physics steps",
    )


def test_the_plant_clock_matches_the_record_when_the_steps_divide_the_period(plant):
    res = run_physical(
        PhysicalScenario(FIG8, 0.01), leg_control="independent", mujoco_options=MujocoOptions(timestep=5e-4)
    )
    assert len(res.times) == 10 and res.setup["physics_dt"] == 5e-4
    t0 = plant.time
    plant.advance(np.zeros(4), 1e-3)
    assert plant.time - t0 == pytest.approx(1e-3, abs=1e-15)


@pytest.mark.parametrize(
    ("args", "match"),
    [
        ((np.zeros(2), 1e-3), r"command must have shape \(4,\)"),
        ((np.full(4, np.nan), 1e-3), "command must be finite"),
        ((np.zeros(4), -1.0), "whole number"),
        ((np.zeros(4), np.nan), "duration must be finite"),
        ((np.zeros(4), 1.1e-3), "whole number"),
        (("abcd", 1e-3), "command"),
    ],
)
def test_plant_advance_checks_its_inputs(plant, args, match):
    t0 = plant.time
    _raises(lambda: plant.advance(*args), match)
    assert plant.time == t0  # nothing ran


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"initial_forces": [1.0, 2.0, 3.0]}, r"initial_forces must have shape \(4,\)"),
        ({"initial_forces": [np.nan] * 4}, "initial_forces must be finite"),
        ({"initial_forces": [1e9] * 4}, r"chamber pressures outside \[0, supply"),
        ({"seed": -1}, "seed must be a non-negative integer"),
    ],
)
def test_plant_construction_checks(kwargs, match):
    body = MujocoShoulder(ROBOT, PlatformDynamics())
    _raises(lambda: PhysicalPlant(body, **kwargs), match)


def test_a_robot_whose_legs_leave_the_cylinders_stroke_is_refused():
    """A geometry with stroke 0.30-0.60 m on the default cylinders (0.15-0.40 m): the piston was
    clipped to its stroke while the leg moved on (the same chamber volume at 0.45 and 0.55 m).
    Refused; cylinders that cover it are accepted."""
    robot = HydraulicShoulder(ShoulderGeometry(stroke_min=0.30, stroke_max=0.60, lb=0.30, lp=0.35))
    body = MujocoShoulder(robot, PlatformDynamics())
    _raises(lambda: PhysicalPlant(body), r"legs' stroke \[0.3, 0.6\] m .* not within the cylinders' \[0.15, 0.4\] m")
    PhysicalPlant(body, HydraulicLeg(closed_length=0.30, stroke=0.30))


def test_at_rest_forces_at_the_edge_of_the_range_give_pressures_within_supply():
    """The range the error message states is the exact one: its ends give a chamber at 0 or at supply."""
    body = MujocoShoulder(ROBOT, PlatformDynamics())
    p = PhysicalPlant(body)
    with pytest.raises(ShoulderOptError) as info:
        p.set_forces_at_rest([1e9] * 4)
    lo, hi = (float(v) for v in str(info.value).split("[")[-1].split("]")[0].split(","))
    supply = p.leg.cylinder.supply_pressure
    for f in (lo, hi):  # printed to 6 digits: just inside, a chamber is at 0 or at supply
        p.set_forces_at_rest([f * (1 - 1e-5)] * 4)
        pressures = p.pressures
        assert pressures.min() >= 0.0 and pressures.max() <= supply
        assert min(pressures.min(), supply - pressures.max()) < 1e-4 * supply
        with pytest.raises(ShoulderOptError, match="outside"):
            p.set_forces_at_rest([f * (1 + 1e-5)] * 4)


# ------------------------------------------------------------------ run_physical options
@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"leg_control": "independent", "solver": "daqp"}, "solver: the MPC's settings"),
        ({"leg_control": "independent", "horizon": 5}, "horizon: the MPC's settings"),
        ({"leg_control": "independent", "mpc_dt": 0.02}, "mpc_dt: the MPC's settings"),
        ({"detect_faults": "maybe"}, "detect_faults must be True or False"),
        ({"fault_reaction": "stop"}, "fault_reaction must be one of"),
        ({"fault_reaction": "hold", "leg_control": "independent"}, "fault_reaction='hold' acts on a detected fault"),
        ({"fault_reaction": "hold", "detect_faults": False}, "needs leg_control='allocation' and detect_faults=True"),
        ({"trajectory": "cone"}, "trajectory must be a Trajectory"),
        ({"leg": "x"}, "leg must be a HydraulicLeg"),
        ({"gains": {}}, "gains must be a CascadeGains"),
        ({"leg_control": "independent", "servo_gains": "x"}, "servo_gains must be a ServoGains"),
        ({"seed": -1}, "seed must be a non-negative integer"),
        ({"seed": 1.5}, "seed must be a non-negative integer"),
        ({"control_dt": "0.001"}, "control_dt must be a real number"),
        ({"control_dt": True}, "control_dt must be a real number"),
        ({"duration": 1e-5}, "at least one control period"),
        ({"mujoco_options": {"timestep": 1e-3}}, "mujoco_options must be a MujocoOptions"),
        ({"fault": ActuatorFault(1, "stuck", 0.005), "robot": "x"}, "robot must be a HydraulicShoulder"),
    ],
)
def test_run_physical_refuses_what_it_would_ignore_or_trip_over(kwargs, match):
    args = {"trajectory": FIG8, "duration": 0.01, **kwargs}
    fields = {f.name for f in dataclasses.fields(PhysicalScenario)}
    scenario = {k: v for k, v in args.items() if k in fields}
    options = {k: v for k, v in args.items() if k not in fields}
    _raises(lambda: run_physical(PhysicalScenario(**scenario), **options), match)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"duration": -1.0}, "duration must be positive"),
        ({"duration": float("nan")}, "duration must be finite"),
        ({"payload": 60.0}, r"payload mass must lie in \[0, 50\] kg"),
        ({"payload_height": 2.0}, "payload centre of mass must lie within 1 m"),
        ({"mount": "roof"}, "mount must be one of"),
        ({"length_noise": -1e-4}, r"length_noise must be >= 0 \[m\]"),
        ({"pressure_noise": float("inf")}, "pressure_noise must be finite"),
        ({"fault": "stuck"}, "fault must be an ActuatorFault or None, got str"),
        ({"seed": -2}, "seed must be a non-negative integer"),
        ({"fault": ActuatorFault(1, "stuck", 0.01)}, r"fault's time 0.01 s is not within the run \(0.01 s\)"),
    ],
)
def test_physical_scenario_is_validated_once_when_built(kwargs, match):
    """The scenario is a value: every field is checked when it is built (and by replace), before
    any MuJoCo model exists."""
    _raises(lambda: PhysicalScenario(FIG8, **{"duration": 0.01, **kwargs}), match)
    base = PhysicalScenario(FIG8, 0.01)
    _raises(lambda: base.replace(**kwargs), match)
    assert base.replace(seed=3).seed == 3 and base.seed == 0


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: CascadeGains(preload=True), "CascadeGains.preload must be a real number"),
        (lambda: CascadeGains(preload="250"), "CascadeGains.preload must be a real number"),
        (lambda: CascadeGains(preload=None), "CascadeGains.preload must be a real number"),
        (lambda: CascadeGains(continuity=True), "CascadeGains.continuity must be a real number"),
        (lambda: CascadeGains(lock_settle_time=-0.01), r"CascadeGains.lock_settle_time must be finite and >= 0 \[s\]"),
        (lambda: CascadeGains(lock_settle_time=math.inf), "CascadeGains.lock_settle_time must be finite"),
        (lambda: CascadeGains(lock_settle_time="0.02"), "CascadeGains.lock_settle_time must be a real number"),
        (lambda: ServoGains(position_gain="abc"), "ServoGains.position_gain must be a real number"),
        (lambda: MujocoOptions(stroke_stops="false"), "stroke_stops must be True or False"),
        (lambda: ActuatorFault(0, "stuck", 0.1, bias=5e5), "bias is the offset of a sensor_bias fault"),
        (lambda: payload_body(5.0, radius=-1.0), "payload radius"),
        (lambda: payload_body(5.0, radius=True), "payload radius must be a real number"),
        (lambda: PoseObserver(ROBOT, np.zeros(3), -1.0, 60.0, 10.0), "PoseObserver.dt"),
        (lambda: PoseObserver(ROBOT, np.zeros(3), 1e-3, np.nan, 10.0), "PoseObserver.bandwidth"),
    ],
)
def test_physical_value_types(make, match):
    _raises(make, match)


def test_sensor_bias_default_and_leg_unlock_checks():
    assert ActuatorFault(2, "sensor_bias", 0.5).bias == 1e6 and ActuatorFault(2, "limp", 0.5).bias is None
    body = MujocoShoulder(ROBOT, PlatformDynamics())
    for leg in (7, True, "1"):
        _raises(lambda leg=leg: body.unlock_leg(leg), "leg must be an integer in 0..3")


# ------------------------------------------------------------------ trajectories
def test_overflowing_trajectories_are_refused_even_without_a_workspace_limit():
    w = np.radians([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0]])
    for limit in (math.radians(30), None):
        _raises(lambda limit=limit: CubicWaypointTrajectory([0, 1], w, np.full((2, 3), 1e308), limit), "is not finite")
    _raises(lambda: CubicWaypointTrajectory([0, 1], w, velocities="ab"), "velocities must be a real numeric array")
    _raises(lambda: CubicWaypointTrajectory([0, 1], w, velocities=np.zeros((2, 3), bool)), "velocities")
    _raises(lambda: ConeTrajectory(0.1, 1.0, ramp=1e200), "ramp must lie in")
    _raises(lambda: SampledTrajectory.from_csv(None), "path must be a file path")


def test_trajectories_keep_their_own_read_only_data():
    end = np.radians([10.0, 0.0, 0.0])
    tr = MinimumJerkTrajectory([0.0, 0.0, 0.0], end, 1.0)
    end[0] = 5.0  # the caller's array is not the trajectory's
    np.testing.assert_allclose(tr.angles(1.0), np.radians([10.0, 0.0, 0.0]))
    with pytest.raises(ValueError, match="read-only"):
        tr.end[0] = 10.0  # it would skip the workspace check
    t = np.array([0.1, 0.2])
    sample = tr.evaluate(t)
    t[0] = 99.0
    np.testing.assert_array_equal(sample.times, [0.1, 0.2])


# ------------------------------------------------------------------ task runner and design
def test_serial_runner_retries_like_dask():
    calls = []

    def flaky(item):
        calls.append(item)
        if len(calls) < 3:
            raise RuntimeError("transient")
        return item * 2

    with TaskRunner(serial=True, retries=2) as runner:
        assert [(i, r, e) for i, r, e in runner.map_unordered(flaky, [5])] == [(0, 10, None)]
    assert calls == [5, 5, 5]
    calls.clear()
    with TaskRunner(serial=True, retries=0) as runner:
        (_, result, error), *_ = runner.map_unordered(flaky, [5])
    assert result is None and isinstance(error, RuntimeError) and calls == [5]


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"serial": True, "n_workers": 3}, "n_workers size and start the local cluster: a serial run has no workers"),
        ({"serial": True, "start_method": "spawn"}, "start_method"),
        ({"scheduler": "tcp://127.0.0.1:1", "n_workers": 2}, "a running scheduler has its own workers"),
        ({"serial": "no"}, "serial must be True or False"),
        ({"serial": True, "warm_up": 5}, "warm_up must be a function"),
    ],
)
def test_task_runner_refuses_ignored_or_wrong_options(kwargs, match):
    _raises(lambda: TaskRunner(**kwargs), match)


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: optimise_design(runner=TaskRunner(serial=True), serial=True), "serial: the runner given has its own"),
        (lambda: optimise_design(runner="x"), "runner must be a TaskRunner"),
        (lambda: optimise_design(seed=-1, serial=True), "seed must be a non-negative integer"),
        (lambda: optimise_design(min_torque_capacity=True, serial=True), "min_torque_capacity must be a real"),
        (lambda: optimise_design(min_torque_capacity=math.inf, serial=True), "min_torque_capacity must be finite"),
        (lambda: DesignBounds(lb=5), r"DesignBounds.lb must be a pair"),
        (lambda: DesignBounds(lb=(1, 2, 3)), r"DesignBounds.lb must be a pair"),
        (lambda: DesignBounds(lb=("a", 1)), "DesignBounds.lb must be a real number"),
        (lambda: evaluate_design([0.2] * 6, MetricSettings()), "x must be 7 finite numbers"),
        (lambda: geometry_of({}), "a design row needs"),
    ],
)
def test_design_api_refuses_bad_input(call, match):
    _raises(call, match)


# ------------------------------------------------------------------ benchmark API
def _set(name, q):
    qp = QuadraticProgram(P=np.eye(2), q=np.asarray(q, dtype=float), lb=-np.ones(2), ub=np.ones(2))
    return ProblemSet(name, (BenchProblem(f"{name}0", "s", 0, qp),))


def test_run_benchmark_refuses_a_directory_of_another_set(tmp_path):
    """The workers read the problems from set_dir and the records take pset's names: another set
    there gave its objectives under these names."""
    a, b = _set("A", [0.5, 0.0]), _set("B", [3.0, 1.0])
    save_problem_set(b, tmp_path / "b")
    _raises(lambda: run_benchmark(a, ["osqp"], set_dir=tmp_path / "b", isolate=False, progress=False), "does not hold")
    save_problem_set(a, tmp_path / "a")
    res = run_benchmark(a, ["osqp"], settings=["default"], modes=["cold"], set_dir=tmp_path / "a", isolate=False,
                        progress=False)  # fmt: skip
    assert [r.problem for r in res.records] == ["A0"]


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"solvers": "osqp"}, "solvers must be a sequence of names"),
        ({"solvers": ["osqp"], "time_limit": "1"}, "time_limit must be a positive finite number"),
        ({"solvers": ["osqp"], "time_limit": -1.0}, "time_limit"),
        ({"solvers": ["osqp"], "time_limit": math.nan}, "time_limit"),
    ],
)
def test_run_benchmark_arguments(kwargs, match):
    _raises(lambda: run_benchmark(_set("A", [0.0, 0.0]), progress=False, isolate=False, **kwargs), match)


def test_problem_set_api_checks(tmp_path):
    pset = _set("A", [0.0, 0.0])
    for bad in (0, -1, 1.5):
        _raises(lambda bad=bad: pset.subset(per_sequence=bad), "per_sequence must be")
    _raises(lambda: shgeom([1.0, 2.0], shift=math.nan), "shift must be a positive finite number")
    _raises(lambda: ProblemSet(5, [1, 2]), "ProblemSet.name")
    _raises(lambda: ProblemSet("A", [1, 2]), "ProblemSet.problems must be a sequence of BenchProblem")
    qp = pset.problems[0].problem
    bad_meta = ProblemSet("M", (BenchProblem("m0", "s", 0, qp, meta={"x": object()}),))
    _raises(lambda: save_problem_set(bad_meta, tmp_path / "m"), "meta must be JSON-serialisable")
    assert not (tmp_path / "m").exists()  # nothing written
    (tmp_path / "j").mkdir()
    (tmp_path / "j" / "manifest.json").write_text("{not json")
    _raises(lambda: load_problem_set(tmp_path / "j"), "not JSON")
    save_problem_set(pset, tmp_path / "k")
    (tmp_path / "k" / "problems.npz").unlink()
    _raises(lambda: load_problem_set(tmp_path / "k"), "problems.npz is missing")


def test_a_maros_meszaros_variable_naming_no_set_is_an_error(tmp_path, monkeypatch):
    """$SHOULDER_OPT_MAROS_MESZAROS naming a folder without the set fell through to another set (the
    shared one beside the checkout): the user ran what they did not name. Now it is an InputError."""
    from shoulder_opt.bench.maros import ENV_VAR, default_directory

    monkeypatch.setenv(ENV_VAR, str(tmp_path / "absent"))
    _raises(default_directory, "holds no Maros-Meszaros set")
    monkeypatch.delenv(ENV_VAR)
    found = default_directory()
    assert found is None or (found / "reference_objectives.json").is_file()

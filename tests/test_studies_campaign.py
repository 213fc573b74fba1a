"""Campaign specs and runs (serial, no Dask): bad specs rejected before anything runs, seeds derived
from the task, the same task giving the same row, an interrupted campaign resumed without rerunning
or duplicating rows, the report, the CLI's one-line errors."""

from __future__ import annotations

import math

import pytest

from shoulder_opt.cli import main
from shoulder_opt.errors import ShoulderOptError
from shoulder_opt.studies import campaign as campaign_module
from shoulder_opt.studies.campaign import TIMING_COLUMNS, TaskStatus, read_results, run_campaign, run_task
from shoulder_opt.studies.errors import CampaignError, SpecError, StudyError
from shoulder_opt.studies.spec import PARAMETERS, load_spec, parse_spec, task_id, task_seed

pytest.importorskip("pyarrow")
pytest.importorskip("pandas")


RANDOM = {"mode": "random", "samples": 3}


def _spec(**params):
    return {"campaign": {"name": "t", "duration": 0.12, "settle_time": 0.0, "seed": 7}, "parameters": params}


@pytest.mark.parametrize(
    ("data", "match"),
    [
        (_spec(nosie=[0.0]), "unknown parameter"),
        ({"campaign": {"name": "t", "durations": 1.0}}, "unknown key"),
        ({"campaign": {}, "params": {}}, "unknown table"),
        (_spec(noise=[]), "empty grid"),
        (_spec(noise={"min": 1e-4, "max": 0.0, "num": 3}), "bad range"),
        (_spec(noise={"min": 0.0, "max": 1e-4}), "min, max, num"),
        (_spec(noise=[-1e-4]), "outside"),
        (_spec(fault_leg=[5]), "outside"),
        (_spec(fault=["broken"]), "expected one of"),
        (_spec(horizon=[2.5]), "integer"),
        (_spec(noise={"uniform": [0.0, 1e-4]}), "needs mode"),
        (_spec(lk=[0.3]), "invalid geometry"),
        (_spec(solver=["no-such-solver"]), "solver"),
        (
            _spec(fault=["sensor_bias"], fault_time=[0.05], estimator=["truth"]),
            "needs an estimator that detects sensor faults",
        ),
        ({"campaign": {"mode": "random"}, "parameters": {}}, "samples"),
        (
            {"campaign": {"mode": "random", "samples": 3}, "parameters": {"noise": {"uniform": [1e-4, 0.0]}}},
            "bad range",
        ),
        (
            {"campaign": {"mode": "random", "samples": 3}, "parameters": {"noise": {"loguniform": [0.0, 1e-4]}}},
            "low > 0",
        ),
        ({"campaign": {"mode": "sweep"}}, "mode"),
        ({"campaign": {"duration": -1.0}}, "duration"),
        ({"campaign": {"duration": 0.1, "settle_time": 0.5}}, "settle_time must be shorter than duration"),
        ({"campaign": {"mode": "random", "samples": 3, "seed": -1}}, "seed must be >= 0"),
        ({"campaign": {"mode": "grid", "samples": 3}}, "samples: the number of draws of random mode"),
        ({"campaign": {"mode": "random", "samples": 3, "replicates": 2}}, "replicates: repetitions of grid points"),
        (_spec(period=[2e9]), "outside"),
        # a fault the run never reaches, a settling time with no sample after it (review, session 15)
        (_spec(fault=["limp"], fault_time=[5.0]), "fault limp at fault_time 5 s is not within the run"),
        (_spec(fault=["sensor_bias"], fault_time=[0.115]), "is not within the run"),
        ({"campaign": {"duration": 0.3, "settle_time": 0.295}}, "no sample after settle_time 0.295 s"),
    ],
)
def test_bad_specs_are_rejected_before_anything_runs(data, match, tmp_path):
    with pytest.raises(SpecError, match=match) as info:
        parse_spec(data)
    assert isinstance(info.value, ShoulderOptError)


def test_bad_spec_file_creates_nothing_and_the_cli_says_so_in_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('[campaign]\nname = "x"\n[parameters]\nnoise = []\n')
    out = tmp_path / "out"
    with pytest.raises(SpecError):
        run_campaign(bad, out, serial=True)
    assert not out.exists()
    assert main(["campaign", "run", str(bad), "--out", str(out), "--serial"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "empty grid" in err
    (tmp_path / "broken.toml").write_text("[campaign\n")
    assert main(["campaign", "run", str(tmp_path / "broken.toml")]) == 2
    (tmp_path / "binary.toml").write_bytes(b"\xff\xfe\x00campaign")
    with pytest.raises(SpecError, match="not UTF-8 text"):
        load_spec(tmp_path / "binary.toml")
    assert main(["campaign", "report", str(tmp_path / "nothing")]) == 2
    assert main(["design", "--objectives", "conditioning", "--serial", "--budget", "4"]) == 2


def test_example_spec_is_valid():
    spec = load_spec("examples/campaign.toml")
    # 3 noises x 3 payloads x (fault none: its leg does not act, once; limp, sensor_bias: 2 legs) x 2 replicates
    assert len(spec.tasks) == 3 * 3 * (1 + 2 + 2) * 2
    assert len(set(spec.task_ids())) == len(spec.tasks)


def test_parameters_that_do_not_act_in_a_task_do_not_multiply_it():
    """A grid over fault_size with fault = none, or over the amplitude of the fixed book trajectory,
    is one scenario (it ran as several identical tasks); where they act they still multiply."""
    sizes = [1e-3, 2e-3, 3e-3]
    spec = parse_spec(_spec(fault=["none", "sensor_bias", "sensor_stuck", "limp"], fault_size=sizes, fault_time=[0.05]))
    by_fault: dict[str, set] = {}
    for t in spec.tasks:
        by_fault.setdefault(t["fault"], set()).add(t["fault_size"])
    assert by_fault == {"none": {2e-3}, "sensor_bias": set(sizes), "sensor_stuck": {2e-3}, "limp": {2e-3}}
    spec = parse_spec(_spec(trajectory=["book", "cone"], amplitude_deg=[10.0, 20.0], period=[2.0, 4.0]))
    assert sorted((t["trajectory"], t["amplitude_deg"], t["period"]) for t in spec.tasks) == [
        ("book", 20.0, 4.0),
        ("cone", 10.0, 2.0),
        ("cone", 10.0, 4.0),
        ("cone", 20.0, 2.0),
        ("cone", 20.0, 4.0),
    ]
    assert len(set(spec.task_ids())) == len(spec.tasks)


def test_grid_and_random_expansion_and_seeds():
    spec = parse_spec(_spec(noise=[0.0, 1e-4], payload_mass={"min": 0.0, "max": 2.0, "num": 3}))
    assert len(spec.tasks) == 6
    assert {t["payload_mass"] for t in spec.tasks} == {0.0, 1.0, 2.0}
    assert all(t["horizon"] == PARAMETERS["horizon"].default for t in spec.tasks)
    seeds = [task_seed(t, spec.seed) for t in spec.tasks]
    assert len(set(seeds)) == 6
    # the seed depends on the parameters only: the same task in another spec (another order) has the same seed
    other = parse_spec(_spec(payload_mass=[2.0, 1.0, 0.0], noise=[1e-4, 0.0]))
    assert sorted(task_seed(t, 7) for t in other.tasks) == sorted(seeds)
    assert sorted(other.task_ids()) == sorted(spec.task_ids())
    # ... and on the campaign seed
    assert task_seed(spec.tasks[0], 8) != seeds[0] and task_id(spec.tasks[0], 8) != spec.task_ids()[0]
    rnd = {"campaign": {"mode": "random", "samples": 5, "seed": 3},
           "parameters": {"noise": {"loguniform": [1e-6, 1e-4]}, "fault_leg": {"integers": [1, 4]}}}  # fmt: skip
    a, b = parse_spec(rnd), parse_spec(rnd)
    assert a.tasks == b.tasks and len({t["noise"] for t in a.tasks}) == 5
    assert all(1e-6 <= t["noise"] <= 1e-4 and 1 <= t["fault_leg"] <= 4 for t in a.tasks)


def _deterministic(row):
    return {k: v for k, v in row.items() if k not in TIMING_COLUMNS}


def _same(a, b):
    assert a.keys() == b.keys()
    for k in a:
        if isinstance(a[k], float) and math.isnan(a[k]):
            assert math.isnan(b[k]), k
        else:
            assert a[k] == b[k], k


def test_the_same_task_gives_the_same_row_and_the_seed_matters():
    spec = parse_spec(_spec(noise=[1e-4], fault=["sensor_bias"], fault_time=[0.05]))
    task = spec.tasks[0]
    r1, r2 = run_task(task, 0.12, 0.0, 7), run_task(dict(task), 0.12, 0.0, 7)
    assert r1["status"] == "ok", r1["error"]
    assert 0.0 <= r1["alarm_delay_s"] <= 0.07 and r1["false_alarms"] == 0  # a 2 mm bias is alarmed at once
    _same(_deterministic(r1), _deterministic(r2))
    r3 = run_task({**task, "replicate": 1}, 0.12, 0.0, 7)
    assert r3["seed"] != r1["seed"] and r3["rms_error_deg"] != r1["rms_error_deg"]


@pytest.mark.parametrize("estimator", ["lsq", "filter"])
def test_sensor_faults_are_injected_by_the_simulation_and_measured(estimator):
    """Each sensor-fault class reaches the estimator through the simulation's SensorFault: a 5 mm
    bias on leg 3 is alarmed within a sample and leg 3 is the one named (isolation within 5
    samples for the filter, the issue's target); a dropout is alarmed at its first sample; no
    alarm before the onset (noise-free lengths)."""
    base = parse_spec(_spec(fault=["sensor_bias"], fault_leg=[3], fault_time=[0.05], estimator=[estimator]))
    task = {**base.tasks[0], "fault_size": 5e-3}
    row = run_task(task, 0.15, 0.0, 7)
    assert row["status"] == "ok", row["error"]
    assert row["false_alarms"] == 0 and 0.0 <= row["alarm_delay_s"] <= 0.011, row
    if estimator == "filter":
        assert row["isolated_leg"] == 3 and row["detection_delay_s"] <= 0.05 + 1e-9, row
    drop = run_task({**task, "fault": "sensor_dropout"}, 0.1, 0.0, 7)
    assert drop["status"] == "ok" and drop["alarm_delay_s"] == 0.0 and drop["false_alarms"] == 0, drop


class _Stop(Exception):
    pass


def test_interrupted_campaign_resumes_without_duplicates(tmp_path):
    spec = parse_spec(_spec(noise=[0.0, 1e-4], fault=["none", "limp"], fault_time=[0.04]))
    out = tmp_path / "c"
    seen = []

    def interrupt(rows):
        seen.extend(rows)
        if len(seen) >= 2:
            raise _Stop

    with pytest.raises(_Stop):
        run_campaign(spec, out, serial=True, chunk_size=1, flush_rows=1, on_rows=interrupt)
    first = read_results(out)
    assert len(first) == 2 and first["task_id"].is_unique
    res = run_campaign(spec, out, serial=True, chunk_size=1)
    assert (res.skipped, res.ran, res.failed) == (2, 2, {})
    df = read_results(out)
    assert sorted(df["task_id"]) == sorted(spec.task_ids())
    again = run_campaign(spec, out, serial=True)
    assert (again.skipped, again.ran) == (4, 0)
    assert len(read_results(out)) == 4
    # the same campaign with another duration or settle time: its rows would not be rerun, so it is refused
    for change in ({"duration": 0.2}, {"settle_time": 0.05}):
        data = _spec(noise=[0.0, 1e-4], fault=["none", "limp"], fault_time=[0.04])
        data["campaign"].update(change)
        with pytest.raises(CampaignError, match="run with other settings"):
            run_campaign(parse_spec(data), out, serial=True)
    assert len(read_results(out)) == 4
    # ... and with other parameters: the report would mix both campaigns' tasks (it read 3 rows of 2 tasks)
    with pytest.raises(CampaignError, match=r"run from another spec \(changed: parameters.noise\)"):
        run_campaign(parse_spec(_spec(noise=[0.0, 2e-4], fault=["none", "limp"], fault_time=[0.04])), out, serial=True)
    assert len(read_results(out)) == 4
    # the resumed dataset has the rows a fresh run gives
    fresh = {r["task_id"]: r for r in (run_task(t, spec.duration, spec.settle_time, spec.seed) for t in spec.tasks)}
    for row in df.to_dict("records"):
        got, want = _deterministic(row), _deterministic(fresh[row["task_id"]])
        _same({k: got[k] for k in want}, want)


def test_report_from_the_dataset(tmp_path):
    spec = parse_spec(_spec(noise=[0.0, 1e-4], fault=["none", "sensor_bias"], fault_time=[0.02]))
    out = tmp_path / "c"
    run_campaign(spec, out, serial=True)
    assert main(["campaign", "report", str(out)]) == 0
    text = (out / "report.md").read_text()
    assert "4 rows" in text and "## By noise" in text
    assert (out / "plots" / "error_vs_noise.png").stat().st_size > 0
    assert (out / "plots" / "detection_delay.png").exists()


def test_a_task_that_raises_gives_an_error_row_and_another_campaign_is_refused(tmp_path):
    task = {**parse_spec(_spec()).tasks[0], "lk": 0.3}  # past the spec's validation: the run raises
    row = run_task(task, 0.05, 0.0, 7)
    assert row["status"] == TaskStatus.ERROR and not TaskStatus(row["status"]).ok
    assert "GeometryError" in row["error"] and "lk" in row["error"] and math.isnan(row["rms_error_deg"])
    out = tmp_path / "c"
    run_campaign(parse_spec(_spec()), out, serial=True)
    other = _spec()
    other["campaign"]["name"] = "another"
    with pytest.raises(CampaignError, match="holds campaign"):
        run_campaign(parse_spec(other), out, serial=True)
    with pytest.raises(StudyError, match="chunk_size"):
        run_campaign(parse_spec(_spec()), out, serial=True, chunk_size=0)
    for bad, match in (
        ({"flush_rows": 0}, "flush_rows must be a positive integer"),
        ({"flush_rows": "10"}, "flush_rows must be a positive integer"),
        ({"flush_seconds": "10"}, "flush_seconds must be a real number"),
        ({"flush_seconds": float("nan")}, "flush_seconds must be finite"),
        ({"flush_seconds": 0.0}, "flush_seconds must be positive"),
    ):
        with pytest.raises(StudyError, match=match):
            run_campaign(parse_spec(_spec()), out, serial=True, **bad)


@pytest.mark.parametrize(
    ("options", "match"),
    [
        ({"retries": -1}, "retries"),
        ({"serial": "yes"}, "serial must be True or False"),
        ({"n_workers": 0}, "n_workers"),
        ({"progress": 1}, "progress must be True or False"),
        ({"start_method": "thread"}, "start_method"),
    ],
)
def test_bad_runner_options_write_nothing(tmp_path, options, match):
    """Regression: the runner's options were checked after ``campaign.json`` and ``results/`` were
    written (``campaign run ... --retries -1`` left both behind)."""
    out = tmp_path / "c"
    with pytest.raises(StudyError, match=match):
        run_campaign(parse_spec(_spec()), out, **{"serial": True, **options})
    assert not out.exists()


def test_a_bug_in_one_task_fails_that_task_only(tmp_path, monkeypatch, capsys):
    """A task raising an exception that is not the package's (a bug) is reported failed under its
    own id; the other tasks of its chunk still give their rows (the whole chunk used to be failed
    with that task's error), and a rerun runs only the failed one."""
    spec = parse_spec(_spec(noise=[0.0, 1e-4], fault=["none", "limp"], fault_time=[0.04]))
    bad = spec.tasks[1]
    real = campaign_module.run_task

    attempts = []

    def buggy(task, *args, **kwargs):
        if task == bad:
            attempts.append(1)
            raise ZeroDivisionError("a bug in one task")
        return real(task, *args, **kwargs)

    monkeypatch.setattr(campaign_module, "run_task", buggy)
    out = tmp_path / "c"
    res = run_campaign(spec, out, serial=True, chunk_size=len(spec.tasks), retries=2, progress=True)
    n = len(spec.tasks)
    assert f"{n}/{n}" in capsys.readouterr().err.split("\r")[-1]  # the bar counts the failed task too
    assert res.failed == {task_id(bad, spec.seed): "ZeroDivisionError: a bug in one task"}
    assert len(attempts) == 3  # the task's own retries; the chunk is not rerun
    assert res.ran == len(spec.tasks) - 1
    assert sorted(read_results(out)["task_id"]) == sorted(set(spec.task_ids()) - {task_id(bad, spec.seed)})
    monkeypatch.setattr(campaign_module, "run_task", real)
    again = run_campaign(spec, out, serial=True)
    assert (again.skipped, again.ran, again.failed) == (len(spec.tasks) - 1, 1, {})


@pytest.mark.parametrize("command", [["campaign", "run", "examples/campaign.toml"], ["design", "--budget", "4"]])
@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--serial", "--scheduler", "tcp://127.0.0.1:1"], "--serial and --scheduler exclude each other"),
        (["--serial", "--workers", "3"], "--workers sizes the local cluster"),
        (["--scheduler", "tcp://127.0.0.1:1", "--workers", "3"], "a running scheduler has its own workers"),
    ],
)
def test_cluster_options_that_would_be_ignored_are_refused(command, extra, message, tmp_path, capsys):
    assert main([*command, *extra, "--out", str(tmp_path / "out")]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_a_spec_built_directly_gets_the_same_checks():
    """CampaignSpec is what parse_spec returns; built by hand (or edited with dataclasses.replace)
    it is checked the same way, so a task with a text noise or a missing parameter never runs."""
    import dataclasses

    spec = parse_spec(_spec(noise=[0.0, 1e-4]))
    bad_task = {**spec.tasks[0], "noise": "loud"}
    for change, match in (
        ({"tasks": (bad_task,)}, "parameter 'noise': expected a number"),
        ({"tasks": ({k: v for k, v in spec.tasks[0].items() if k != "fault"},)}, "every parameter"),
        ({"tasks": ()}, "non-empty tuple"),
        ({"settle_time": 5.0}, "settle_time < duration"),
        ({"seed": -1}, "CampaignSpec.seed"),
        ({"mode": "sweep"}, "mode 'grid' or 'random'"),
        ({"tasks": ({**spec.tasks[0], "lk": 0.3},)}, "invalid geometry"),
    ):
        with pytest.raises(SpecError, match=match):
            dataclasses.replace(spec, **change)
    assert dataclasses.replace(spec, name="other").tasks == spec.tasks

"""Benchmark machinery: metrics on hand-made cases, problem-set round trip, a complete quick run,
and misbehaving backends recorded without stopping the run."""

import math
import os

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.optimize import linprog

from shoulder_opt.bench import (
    BenchProblem,
    ProblemSet,
    charged_runtime,
    is_success,
    load_problem_set,
    run_benchmark,
    save_problem_set,
    shgeom,
)
from shoulder_opt.bench.allocation_set import PRELOAD, build_allocation_set
from shoulder_opt.bench.env import checkout_root, default_out_dir
from shoulder_opt.bench.report import read_csv, summarise
from shoulder_opt.bench.runner import SolveRecord
from shoulder_opt.bench.speed import SPEED_SETS, qp_layer
from shoulder_opt.bench.speed.timing import native_output_silenced, write_report
from shoulder_opt.cli import main
from shoulder_opt.errors import InputError
from shoulder_opt.kinematics import HydraulicShoulder
from shoulder_opt.qp import QuadraticProgram, available_solvers


def test_shifted_geometric_mean_known_values():
    assert shgeom([0.0, 0.0]) == pytest.approx(0.0, abs=1e-12)
    assert shgeom([10.0, 40.0]) == pytest.approx(math.sqrt(20 * 50) - 10)
    assert shgeom([5.0, 5.0, 5.0], shift=1.0) == pytest.approx(5.0)
    # shift damps small outliers: shm lies between the geometric and the arithmetic mean
    v = [1e-3, 100.0]
    assert math.sqrt(1e-3 * 100) < shgeom(v) < np.mean(v)
    with pytest.raises(InputError):
        shgeom([-1.0])
    assert math.isnan(shgeom([]))


@pytest.mark.parametrize(
    "found, res, tol, expected",
    [
        (True, (1e-7, 1e-7, 1e-7), 1e-6, True),
        (True, (1e-5, 1e-7, 1e-7), 1e-6, False),  # primal too large
        (True, (1e-7, 1e-5, 1e-7), 1e-6, False),  # dual too large
        (True, (1e-7, 1e-7, -1e-5), 1e-6, False),  # gap too large (its sign does not matter)
        (False, (0.0, 0.0, 0.0), 1.0, False),  # solver did not report a solution
        (True, (math.nan, 0.0, 0.0), 1.0, False),
    ],
)
def test_success_rule(found, res, tol, expected):
    assert is_success(found, *res, tol) is expected


def _rec(solver, runtime, success, mode="cold", settings="default"):
    return SolveRecord(
        "s",
        "p",
        "seq",
        0,
        solver,
        settings,
        mode,
        "solved" if success else "max_iter",
        success,
        success,
        runtime,
        runtime / 2,
        5,
        1.0,
        1e-9,
        1e-9,
        1e-9,
        3,
    )


def test_failures_are_charged_the_time_limit():
    assert charged_runtime(0.002, True, 1.0) == 0.002
    assert charged_runtime(0.002, False, 1.0) == 1.0
    recs = [_rec("a", 1e-4, True), _rec("a", 2e-4, False), _rec("b", 5e-4, True), _rec("b", 5e-4, True)]
    s = summarise(recs, time_limit=0.01)
    assert s[("default", "cold", "a")]["runtime_shm_us"] == pytest.approx(shgeom([100.0, 10_000.0]))
    assert s[("default", "cold", "a")]["success_rate"] == 50.0
    assert s[("default", "cold", "b")]["runtime_shm_us"] == pytest.approx(500.0)
    assert s[("default", "cold", "a")]["median_us"] == pytest.approx(100.0)  # successes only
    assert s[("default", "cold", "b")]["median_overhead"] == pytest.approx(2.0)


def _small_set():
    rng = np.random.default_rng(0)
    problems = []
    for seq in range(2):
        M = rng.standard_normal((4, 4))
        P = M @ M.T + np.eye(4)
        C = sp.csc_matrix(np.array([[1.0, 1, 0, 0], [0, 0, 1, -1]]))
        for k in range(4):
            q = rng.standard_normal(4)
            problems.append(
                BenchProblem(
                    f"s{seq}_{k}",
                    f"seq{seq}",
                    k,
                    QuadraticProgram(
                        P,
                        q,
                        A=np.ones((1, 4)),
                        b=[0.5],
                        C=C,
                        l=[-1, -np.inf],
                        u=[1, 0.3],
                        lb=-2 * np.ones(4),
                        ub=2 * np.ones(4),
                    ),
                    {"k": k},
                )
            )
    # a three-variable problem for the fake backends to trip on
    problems.append(BenchProblem("tiny", "seq2", 0, QuadraticProgram(np.eye(3), np.ones(3)), {}))
    problems.append(BenchProblem("tiny2", "seq2", 1, QuadraticProgram(2 * np.eye(2), np.ones(2)), {}))
    return ProblemSet("unit", tuple(problems), "hand-made", "tests", 0)


def test_problem_set_round_trip(tmp_path):
    pset = _small_set()
    loaded = load_problem_set(save_problem_set(pset, tmp_path / "unit"))
    assert loaded.name == pset.name and len(loaded.problems) == len(pset.problems) and loaded.seed == 0
    for a, b in zip(pset.problems, loaded.problems, strict=False):
        assert (a.name, a.sequence, a.index, a.meta) == (b.name, b.sequence, b.index, b.meta)
        for f in ("P", "q", "A", "b", "C", "l", "u", "lb", "ub"):
            x, y = getattr(a.problem, f), getattr(b.problem, f)
            if x is None:
                assert y is None
            elif sp.issparse(x):
                assert sp.issparse(y)
                np.testing.assert_array_equal(x.indptr, y.indptr)
                np.testing.assert_array_equal(x.indices, y.indices)
                np.testing.assert_array_equal(x.data, y.data)
            else:
                np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    with pytest.raises(InputError, match="not a problem set"):
        load_problem_set(tmp_path)


def test_quick_run_over_two_backends_writes_a_complete_report(tmp_path):
    solvers = [s for s in ("osqp", "proxqp") if s in available_solvers()]
    assert len(solvers) == 2
    pset = _small_set().subset(per_sequence=3, sequences=2)
    res = run_benchmark(pset, solvers, settings=("default", "mid_accuracy"), out_dir=tmp_path, progress=False)
    assert len(res.records) == 2 * 2 * 2 * len(pset.problems)
    names = {p.name for p in res.files}
    assert names == {"unit.md", "unit.csv.gz", "unit_runtime.png", "unit_success.png"}
    md = (tmp_path / "unit.md").read_text()
    for s in (
        "### default, cold start",
        "### mid_accuracy, sequence mode",
        "## Warm start versus cold start",
        "## Layer overhead",
    ):
        assert s in md
    rows = read_csv(tmp_path / "unit.csv.gz")
    assert len(rows) == len(res.records)
    # at mid accuracy both solvers solve these easy problems, and agree on the optimum
    mid = [r for r in rows if r.settings == "mid_accuracy"]
    assert all(r.success for r in mid)
    by_problem = {}
    for r in mid:
        by_problem.setdefault(r.problem, []).append(r.objective)
    for objs in by_problem.values():
        assert max(objs) - min(objs) < 1e-4 * (1 + abs(objs[0]))


def test_update_replaces_the_rerun_jobs_and_keeps_the_other_rows(tmp_path):
    pset = _small_set().subset(per_sequence=2, sequences=2)
    first = run_benchmark(pset, ["osqp", "proxqp"], settings=("default", "mid_accuracy"), isolate=False, progress=False)
    again = run_benchmark(
        pset, ["proxqp"], settings=("mid_accuracy",), isolate=False, progress=False, previous=first.records,
        out_dir=tmp_path,
    )  # fmt: skip
    assert len(again.records) == len(first.records)
    rerun = {("proxqp", "mid_accuracy", m) for m in ("cold", "warm")}
    kept = [r for r in first.records if (r.solver, r.settings, r.mode) not in rerun]
    assert all(any(k is r for r in again.records) for k in kept)  # the earlier rows, untouched
    new = [r for r in again.records if (r.solver, r.settings, r.mode) in rerun]
    assert len(new) == 2 * len(pset.problems) and not any(n is r for n in new for r in first.records)
    assert {k[2] for k in again.summary} == {"osqp", "proxqp"}  # the report covers both solvers
    assert len(read_csv(tmp_path / "unit.csv.gz")) == len(first.records)
    other = [SolveRecord(**{**vars(first.records[0]), "set": "another"})]
    with pytest.raises(InputError, match="not of the problem set"):
        run_benchmark(pset, ["osqp"], settings=("default",), isolate=False, progress=False, previous=other)


def test_update_from_the_cli_checks_the_earlier_report(tmp_path, capsys):
    common = ["bench", "--set", "diffik", "--quick", "--out", str(tmp_path), "--problem-dir", str(tmp_path / "p")]
    cases = [
        ([], None, "re-runs the solvers named by --solvers"),
        (["--solvers", "osqp"], None, "needs the earlier run's diffik_quick.md and diffik_quick.csv.gz"),
        (["--solvers", "osqp"], "time limit 0.5 s per solve.", "one time limit: diffik_quick.md's is 0.5 s"),
        (["--solvers", "osqp"], "no limit here", "diffik_quick.md's is not stated"),
    ]
    for extra, report, message in cases:
        if report is not None:
            (tmp_path / "diffik_quick.md").write_text(f"# t\n\n- date: then\n\n{report}\n")
            (tmp_path / "diffik_quick.csv.gz").write_bytes(b"")
        assert main([*common, "--update", *extra]) == 2
        assert message in capsys.readouterr().err


def test_qp_set_options_on_speed_sets_are_refused_before_anything_runs(tmp_path, capsys, monkeypatch):
    ran = []
    monkeypatch.setitem(SPEED_SETS, "kinematics", lambda out_dir, quick: ran.append(out_dir))
    cases = [
        (["--set", "kinematics", "--update", "--solvers", "osqp"], "kinematics is a speed benchmark: run it whole"),
        (
            ["--set", "diffik", "--set", "fk", "--set", "kinematics", "--update", "--solvers", "osqp"],
            "fk, kinematics are speed",
        ),
        (["--set", "all", "--update", "--solvers", "osqp"], "--update merges re-run solvers into a QP set's report"),
        (
            ["--set", "kinematics", "--solvers", "osqp"],
            "--solvers applies to the QP sets (allocation, mpc, diffik, maros); kinematics takes",
        ),
        (["--set", "kinematics", "--set", "fk", "--solvers", "osqp", "--settings", "default"], "drop them"),
        (["--set", "fk", "--time-limit", "1", "--regenerate"], "--time-limit and --regenerate apply to the QP"),
        (["--set", "loop", "--problem-dir", "somewhere"], "--problem-dir applies to the QP sets"),
    ]
    for extra, message in cases:
        assert main(["bench", *extra, "--quick", "--out", str(tmp_path)]) == 2
        assert message in capsys.readouterr().err
    assert ran == [] and not any(tmp_path.iterdir())


def test_repeated_updates_of_the_same_rows_do_not_nest(tmp_path, capsys):
    common = ["bench", "--set", "diffik", "--quick", "--settings", "default", "--no-progress"]
    common += ["--out", str(tmp_path), "--problem-dir", str(tmp_path / "p")]
    md = tmp_path / "diffik_quick.md"

    def run(*solvers, update=True):
        assert main([*common, *(["--update"] if update else []), "--solvers", *solvers]) == 0
        capsys.readouterr()
        text = md.read_text()
        head = text[: text.index("\n\n", text.index("- date"))].splitlines()
        return [line.strip() for line in head if "- date: " in line], [line for line in head if "- updated" in line]

    (first,), _ = run("osqp", "proxqp", update=False)
    dates, updates = run("osqp")
    assert dates[1:] == [first] and len(updates) == 1 and "): osqp at default re-run" in updates[0]
    dates, updates = run("proxqp")  # osqp's re-run rows stay: its header stays, one level down
    assert dates[2:] == [first] and len(updates) == 2 and "): osqp at" in updates[1]
    dates, updates = run("osqp", "proxqp")  # every earlier update superseded: back to the first run
    assert dates[1:] == [first] and len(updates) == 1 and "): osqp, proxqp at default re-run" in updates[0]


def test_misbehaving_backends_are_recorded_and_the_run_goes_on(tmp_path):
    pset = _small_set()
    extra = {"raiser": "bench_fakes:raiser", "hanger": "bench_fakes:hanger", "crasher": "bench_fakes:crasher"}
    res = run_benchmark(
        pset,
        ["raiser", "hanger", "crasher"],
        settings=("default",),
        modes=("cold",),
        time_limit=0.2,
        progress=False,
        extra_solvers=extra,
        deadline_margin=0.5,
        startup_allowance=10.0,
    )
    by = {}
    for r in res.records:
        by.setdefault(r.solver, {})[r.problem] = r
    n = len(pset.problems)
    assert all(len(v) == n for v in by.values())  # every problem recorded for every backend
    assert all(r.status == "error" and "backend bug" in r.error for r in by["raiser"].values())
    assert by["hanger"]["tiny"].status == "time_limit" and "killed" in by["hanger"]["tiny"].error
    assert by["crasher"]["tiny"].status == "error" and "worker died" in by["crasher"]["tiny"].error
    # the problems after the hang and the crash were still solved
    assert by["hanger"]["tiny2"].success and by["crasher"]["tiny2"].success
    assert by["hanger"]["s0_0"].success


# ----------------------------------------------------------------------------- speed benchmarks
def test_speed_sets_are_the_cli_names_and_write_where_out_says(tmp_path, monkeypatch, capsys):
    assert set(SPEED_SETS) == {"kinematics", "fk", "allocation-speed", "loop", "qp-layer", "estimation"}
    calls = []

    def fake(out_dir, quick):
        calls.append((out_dir, quick))
        return write_report(
            out_dir, "kinematics_quick" if quick else "kinematics", ["# fake"], {"x": 1.0}, {"peer / lib": 3.0}
        )

    monkeypatch.setitem(SPEED_SETS, "kinematics", fake)
    out = tmp_path / "somewhere"
    assert main(["bench", "--set", "kinematics", "--quick", "--out", str(out)]) == 0
    assert calls == [(out, True)]
    assert (out / "kinematics_quick.md").read_text() == "# fake\n" and (out / "kinematics_quick.json").is_file()
    assert "peer / lib: 3" in capsys.readouterr().out


def test_default_results_directory(tmp_path, monkeypatch):
    (tmp_path / "benchmarks").mkdir()
    (tmp_path / "shoulder_opt").mkdir()
    (tmp_path / "shoulder_opt" / "__init__.py").write_text("")
    monkeypatch.chdir(tmp_path)
    assert checkout_root() == tmp_path and default_out_dir() == tmp_path / "benchmarks" / "results"


def test_native_output_is_silenced_inside_the_block_only(capfd):
    with native_output_silenced():
        os.write(1, b"Running HiGHS banner\n")  # as a C library writes, past sys.stdout
        os.write(2, b"more banner\n")
    os.write(1, b"after\n")
    out, err = capfd.readouterr()
    assert out == "after\n" and err == ""


def test_qp_layer_measurement_on_a_few_samples():
    res = qp_layer.measure(12)
    assert res["samples"] == 12 and res["problem"]["n"] == 120
    assert all(np.isfinite(v) and v > 0 for v in res["ratios"].values())
    # handle and raw solver run the same algorithm from the same warm start: the same iterates
    assert max(res["max_abs_x_difference_handle_vs_raw"].values()) < 1e-6


def test_qp_sets_save_their_problem_sets_under_out(tmp_path, monkeypatch):
    """With --out and no --problem-dir, the generated problem sets go to OUT/problemsets (they went
    to the checkout's benchmarks/problemsets whatever --out said); --problem-dir still decides."""
    import shoulder_opt.cli.bench as cli_bench

    seen = []
    monkeypatch.setattr(cli_bench, "_run_qp_set", lambda name, args, out, problem_dir: seen.append((out, problem_dir)))
    assert main(["bench", "--set", "diffik", "--quick", "--out", str(tmp_path)]) == 0
    assert seen[-1] == (tmp_path, tmp_path / "problemsets")
    assert (
        main(["bench", "--set", "diffik", "--quick", "--out", str(tmp_path), "--problem-dir", str(tmp_path / "p")]) == 0
    )
    assert seen[-1] == (tmp_path, tmp_path / "p")


def test_allocation_set_builds_torques_that_need_a_pull():
    """Regression: the allocation QP set could not be built (``bench --set allocation`` and
    ``--set all`` failed) since a negative preload is refused: a random torque that needs a leg to
    pull has a negative largest achievable minimum force. Such a problem keeps that force as its
    lower bound, and it is feasible: the largest minimum force over ``f = f0 + t n`` within the
    cylinders' push limit (the torque's forces, an LP in (t, m) by scipy) meets the bound."""
    problems = build_allocation_set(quick=True).problems
    preload = [p for p in problems if p.meta["objective"] == "preload"]
    pulls = [p for p in preload if p.meta["preload"] < 0]
    assert pulls and len(preload) == len(problems) // 4
    robot = HydraulicShoulder()
    for p in preload:
        np.testing.assert_array_equal(p.problem.lb, np.full(4, p.meta["preload"]))
        assert p.meta["preload"] <= PRELOAD
    for p in pulls:
        f0 = np.linalg.lstsq(robot.jacobian(p.meta["angles"]).T, p.meta["torque"], rcond=None)[0]
        n = robot.null_vector(p.meta["angles"])
        # maximise m subject to m <= f0_i + t n_i and f0_i + t n_i <= f_max_i (variables t, m)
        A_ub = np.vstack((np.column_stack((-n, np.ones(4))), np.column_stack((n, np.zeros(4)))))
        b_ub = np.concatenate((f0, p.problem.ub - f0))
        lp = linprog([0.0, -1.0], A_ub=A_ub, b_ub=b_ub, bounds=[(None, None)] * 2)
        assert lp.status == 0 and -lp.fun < 0.0  # it needs a pull
        assert -lp.fun >= p.meta["preload"] and -lp.fun - p.meta["preload"] <= 1e-6 * max(1.0, abs(lp.fun)) + 1e-6

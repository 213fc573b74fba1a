"""Run a saved problem set over solvers x settings x modes and write the report files."""

from __future__ import annotations

import math
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from shoulder_opt.bench.metrics import SETTINGS
from shoulder_opt.bench.problemset import ProblemSet, load_problem_set, save_problem_set
from shoulder_opt.bench.report import Summary, markdown_report, plot_report, summarise, write_csv
from shoulder_opt.bench.runner import (
    MODES,
    Job,
    SolveRecord,
    run_job_inline,
    run_job_isolated,
)
from shoulder_opt.errors import InputError
from shoulder_opt.qp import QuadraticProgram


@dataclass(frozen=True)
class BenchmarkResult:
    """Every solve of a benchmark run, their aggregate and the report files written."""

    records: list[SolveRecord]
    summary: Summary
    files: list[Path]


def _kept_records(
    pset: ProblemSet, previous: Sequence[SolveRecord], jobs: set[tuple[str, str, str]]
) -> list[SolveRecord]:
    """The records of ``previous`` that no job of ``jobs`` (solver, settings, mode) replaces."""
    names = {p.name for p in pset.problems}
    for rec in previous:
        if not isinstance(rec, SolveRecord):
            raise InputError(f"previous records must be SolveRecord values, got {type(rec).__name__}")
        if rec.set != pset.name or rec.problem not in names:
            raise InputError(
                f"a previous record of set {rec.set!r}, problem {rec.problem!r} is not of the problem set "
                f"{pset.name!r} run now (regenerated or another set?): run the whole set instead"
            )
    return [r for r in previous if (r.solver, r.settings, r.mode) not in jobs]


def _check_set_dir(pset: ProblemSet, set_dir: str | Path) -> None:
    """InputError unless ``set_dir`` holds ``pset`` (the workers read the problems from there, the
    records are named after ``pset``: another set there would give its answers under these names)."""
    saved = {p.name: p.problem for p in load_problem_set(set_dir).problems}

    def same(name: str, qp: QuadraticProgram) -> bool:
        other = saved.get(name)
        return (
            other is not None
            and (other.n, other.n_eq, other.n_in) == (qp.n, qp.n_eq, qp.n_in)
            and np.array_equal(np.asarray(other.q), np.asarray(qp.q))
        )

    differ = [p.name for p in pset.problems if not same(p.name, p.problem)]
    if differ:
        raise InputError(
            f"set_dir {str(set_dir)!r} does not hold the problem set {pset.name!r} being run ({len(differ)} of its "
            f"problems missing there or with other data, e.g. {differ[0]!r}): pass the directory it was saved to"
        )


def run_benchmark(
    pset: ProblemSet,
    solvers: Sequence[str],
    settings: Sequence[str] = tuple(SETTINGS),
    modes: Sequence[str] = MODES,
    time_limit: float = 1.0,
    out_dir: str | Path | None = None,
    header_lines: Sequence[str] = (),
    isolate: bool = True,
    progress: bool = True,
    extra_solvers: dict[str, str] | None = None,
    set_dir: str | Path | None = None,
    deadline_margin: float = 5.0,
    startup_allowance: float = 30.0,
    report_name: str | None = None,
    previous: Sequence[SolveRecord] = (),
) -> BenchmarkResult:
    """Solve every problem of ``pset`` with every solver, settings and mode, one solve at a time.

    Args:
        pset: the problems (saved to a temporary directory for the workers unless ``set_dir``).
        solvers: solver names of :func:`shoulder_opt.qp.available_solvers` (or of ``extra_solvers``).
        settings: names in :data:`~shoulder_opt.bench.metrics.SETTINGS`.
        modes: ``"cold"`` and/or ``"warm"``.
        time_limit: per solve [s]; a solve that does not answer within about twice this is killed.
        out_dir: where ``<set>.md``, ``<set>.csv.gz`` (every solve) and the PNGs go (nothing written when None).
        report_name: file stem of the report (default the set's name).
        isolate: run each job in a worker process (default); False runs inline (no hang protection).
        deadline_margin, startup_allowance: see :func:`~shoulder_opt.bench.runner.run_job_isolated`.
        previous: records of an earlier run of the same set (``shoulder-opt bench --update``, as
            qpbenchmark updates its results file): the records of every (solver, settings, mode)
            run now are replaced by the new ones, the others are kept, and the summary, report and
            CSV cover both. Their set must be ``pset`` (same name, problems among its problems).
    """
    if not isinstance(pset, ProblemSet):
        raise InputError(f"pset must be a ProblemSet, got {type(pset).__name__}")
    for name, names in (("solvers", solvers), ("settings", settings), ("modes", modes)):
        if isinstance(names, str) or not all(isinstance(x, str) for x in names):
            raise InputError(f"{name} must be a sequence of names (e.g. [{names!r}]), got {names!r}")
    if isinstance(time_limit, bool) or not isinstance(time_limit, (int, float)) or not 0 < time_limit < math.inf:
        raise InputError(f"time_limit must be a positive finite number [s], got {time_limit!r}")
    unknown = [s for s in settings if s not in SETTINGS]
    if unknown:
        raise InputError(f"unknown settings {unknown}; expected some of {list(SETTINGS)}")
    bad_modes = [m for m in modes if m not in MODES]
    if bad_modes:
        raise InputError(f"unknown modes {bad_modes}; expected some of {list(MODES)}")
    if not pset.problems:
        raise InputError(f"problem set {pset.name!r} is empty")
    jobs = [(s, st, m) for s in solvers for st in settings for m in modes]
    records = _kept_records(pset, previous, set(jobs))
    bar = None
    if progress:
        bar = tqdm(
            total=len(jobs) * len(pset.problems), desc=f"bench {pset.name}", unit="solve", leave=False, mininterval=1.0
        )

    def emit(rec: SolveRecord) -> None:
        records.append(rec)
        if bar is not None:
            bar.update(1)

    if set_dir:
        _check_set_dir(pset, set_dir)
    with tempfile.TemporaryDirectory() as tmp:
        directory = str(set_dir) if set_dir else str(save_problem_set(pset, Path(tmp) / pset.name))
        for solver, st, mode in jobs:
            job = Job(directory, solver, st, mode, time_limit, 0, dict(extra_solvers or {}))
            if bar is not None:
                bar.set_postfix_str(f"{solver} {st} {mode}")
            if isolate:
                run_job_isolated(pset, job, emit, deadline_margin, startup_allowance)
            else:
                run_job_inline(pset, job, emit)
    if bar is not None:
        bar.close()
    summary = summarise(records, time_limit)
    files: list[Path] = []
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        sizes = sorted({p.problem.n for p in pset.problems})
        desc = (
            f"{pset.description}\n\n{len(pset.problems)} problems in {len(pset.sequences())} sequences, "
            f"{sizes[0]} to {sizes[-1]} variables; generator `{pset.generator}`, seed {pset.seed}; "
            f"time limit {time_limit:g} s per solve."
        )
        stem = report_name or pset.name
        desc += (
            f"\n\nEvery solve is in `{stem}.csv.gz` beside this report, written by each run and not kept in "
            "git (regenerate it with the run that made this report)."
        )
        lines = markdown_report(f"Solver benchmark: {pset.name}", list(header_lines), summary, desc)
        md = out / f"{stem}.md"
        md.write_text("\n".join(lines) + "\n")
        files += [md, write_csv(records, out / f"{stem}.csv.gz")]
        files += plot_report(records, summary, out / stem)
    return BenchmarkResult(records, summary, files)

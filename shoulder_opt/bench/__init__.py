"""Solver benchmarks on the shoulder's own QPs (qpbenchmark's yardstick plus warm-start sequences)."""

from shoulder_opt.bench.metrics import SETTINGS, charged_runtime, is_success, shgeom
from shoulder_opt.bench.problemset import (
    BenchProblem,
    ProblemSet,
    load_problem_set,
    save_problem_set,
)
from shoulder_opt.bench.runner import SolveRecord
from shoulder_opt.bench.suite import BenchmarkResult, run_benchmark

__all__ = [
    "SETTINGS",
    "BenchProblem",
    "BenchmarkResult",
    "ProblemSet",
    "SolveRecord",
    "charged_runtime",
    "is_success",
    "load_problem_set",
    "run_benchmark",
    "save_problem_set",
    "shgeom",
]

"""Misbehaving 'solvers' for the benchmark runner tests (imported by the worker processes)."""

import os
import time


def raiser(problem, **settings):
    raise RuntimeError("backend bug")


def hanger(problem, **settings):
    if problem.n == 3:
        time.sleep(60)
    from shoulder_opt.qp import solve

    return solve(problem, solver="osqp", **settings)


def crasher(problem, **settings):
    if problem.n == 3:
        os._exit(11)  # like a segfault in a C extension: the process dies without a Python error
    from shoulder_opt.qp import solve

    return solve(problem, solver="osqp", **settings)

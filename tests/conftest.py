import os

# One thread per test process for the native thread pools (OpenBLAS, OpenMP in the solvers, numba):
# with `-n auto` there is one test process per core already, and two pools per core made the suite
# 1.3x slower here (145 s against 109 s on 2 cores). Set before numpy and the solvers are imported.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import pytest  # noqa: E402
from hypothesis import HealthCheck, settings  # noqa: E402

settings.register_profile("default", deadline=None, suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("ci", deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))


#: modules whose tests take longest (Dask processes, subprocess warm-up checks, the physical loop,
#: campaigns, README and CLI subprocess runs): collected first, so that with several test processes
#: (``-n auto``) none of them is left for the end while the other processes idle
SLOW_FIRST = (
    "test_studies_dask.py",
    "test_warm_up.py",
    "test_physical.py",
    "test_studies_campaign.py",
    "test_readme.py",
    "test_cli_kinematics.py",
)


def _test_processes(config) -> int:
    """The number of xdist test processes of this run (0 without ``-n``)."""
    n = config.getoption("numprocesses", default=None)
    if n in ("auto", "logical"):
        return os.cpu_count() or 1
    return int(n or 0)


def pytest_configure(config):
    """With several test processes (the README's ``-n auto``) and a cold numba cache (a fresh
    install, CI), compile every kernel first, in parallel processes (``shoulder_opt.compilation``):
    otherwise each test process compiles the kernels its first tests need, both the same ones at
    once, and the suite ran 2-3x longer the first time. ``SHOULDER_OPT_COMPILE_FIRST=0`` skips it."""
    if hasattr(config, "workerinput") or os.environ.get("SHOULDER_OPT_COMPILE_FIRST", "1") == "0":
        return
    jobs = _test_processes(config)
    if jobs < 2:
        return
    from shoulder_opt.compilation import cache_is_warm, compile_kernels
    from shoulder_opt.errors import ShoulderOptError

    if cache_is_warm():
        return
    try:
        compile_kernels(jobs=jobs)
    except ShoulderOptError as exc:  # the tests compile what is missing and show the real error
        config.issue_config_time_warning(pytest.PytestWarning(f"compiling the kernels first failed: {exc}"), 2)


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(items):
    def rank(item):
        name = item.path.name
        return SLOW_FIRST.index(name) if name in SLOW_FIRST else len(SLOW_FIRST)

    items.sort(key=rank)  # stable: the order inside each group is kept

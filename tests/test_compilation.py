"""Compiling the kernels ahead of use: the lanes, the cache test, the processes and the CLI."""

from __future__ import annotations

import os
import time

import pytest

from shoulder_opt.cli import main
from shoulder_opt.compilation import COSTS, GROUPS, _split, cache_is_warm, compile_kernels
from shoulder_opt.errors import InputError


@pytest.mark.parametrize("jobs", [1, 2, 3, 8])
def test_every_group_goes_to_exactly_one_lane_balanced(jobs):
    lanes = _split(list(GROUPS), jobs)
    assert len(lanes) == min(jobs, len(GROUPS))
    assert sorted(g for lane in lanes for g in lane) == sorted(GROUPS)
    order = list(GROUPS)
    assert all(lane == sorted(lane, key=order.index) for lane in lanes)  # kinematics first where it is
    loads = [sum(COSTS[g] for g in lane) for lane in lanes]
    # longest-first to the least loaded: no lane exceeds the mean by more than the largest group
    assert max(loads) <= sum(COSTS.values()) / len(lanes) + max(COSTS.values())


def _module(tmp_path, name, kernel=True):
    src = tmp_path / f"{name}.py"
    src.write_text("import numba\n_jit = numba.njit(cache=True)\n" if kernel else "x = 1\n")
    return src


def test_cache_is_warm_reads_the_index_files_and_their_times(tmp_path, monkeypatch):
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    src = _module(tmp_path, "kern")
    _module(tmp_path, "plain", kernel=False)  # no kernels: needs no index
    cache = tmp_path / "__pycache__"
    cache.mkdir()
    assert not cache_is_warm(tmp_path)  # no index
    index = cache / "kern.f-3.py311.nbi"
    index.write_text("")
    old = time.time() - 100
    os.utime(index, (old, old))
    assert not cache_is_warm(tmp_path)  # the source is newer: edited since
    os.utime(src, (old - 10, old - 10))
    assert cache_is_warm(tmp_path)
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    assert not cache_is_warm(tmp_path)  # numba caches elsewhere: not known here


def test_compile_kernels_runs_the_groups_in_processes():
    times = compile_kernels(jobs=2, groups=["kinematics", "control"])
    assert set(times) == {"kinematics", "control"} and all(t >= 0 for t in times.values())


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [({"groups": ["kinematic"]}, "groups must be names of"), ({"groups": []}, "groups"), ({"jobs": 0}, "jobs")],
)
def test_bad_arguments(kwargs, match):
    with pytest.raises(InputError, match=match):
        compile_kernels(**kwargs)


def test_cli(capsys):
    assert main(["compile", "--jobs", "1", "--groups", "kinematics"]) == 0
    out = capsys.readouterr().out
    assert "1 kernel groups" in out and "kinematics" in out
    assert main(["compile", "--groups", "kinematics,nope"]) == 2
    assert "nope" in capsys.readouterr().err

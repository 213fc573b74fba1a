"""The kinematics sub-commands print what the library computes and fail cleanly on bad input."""

import numpy as np
import pytest
from helpers import reference_lengths

from shoulder_opt.cli import main


def test_ik_prints_the_vector_loop_lengths(capsys):
    assert main(["ik", "30", "0", "0"]) == 0
    out = capsys.readouterr().out
    expected = reference_lengths(np.radians([30, 0, 0]))
    assert f"{expected[0]:.6f}" in out and f"{expected[3]:.6f}" in out


def test_fk_lists_branches(capsys):
    l = reference_lengths(np.radians([10, -5, 20]))
    assert main(["fk", *map(str, l)]) == 0
    out = capsys.readouterr().out
    assert "(10.000000, -5.000000, 20.000000)" in out and "2 branch(es)" in out


def test_fk_unreachable_is_an_error_not_a_traceback(capsys):
    assert main(["fk", "0.1", "0.2", "0.5", "0.3"]) == 2
    assert "no real forward kinematics" in capsys.readouterr().err


def test_jacobian_and_workspace(capsys, tmp_path):
    assert main(["jacobian", "0", "0", "0"]) == 0
    assert "condition number" in capsys.readouterr().out
    png = tmp_path / "ws.png"
    assert main(["workspace", "--resolution", "9", "--out", str(png)]) == 0
    out = capsys.readouterr().out
    assert "no singularity" in out and png.stat().st_size > 10_000


def test_bad_arguments_exit_with_usage():
    with pytest.raises(SystemExit):
        main(["ik", "1", "2"])


def test_plots_without_matplotlib_fail_with_the_install_hint(monkeypatch, tmp_path, capsys):
    import sys

    from shoulder_opt._plotting import PlottingUnavailable
    from shoulder_opt.kinematics import HydraulicShoulder
    from shoulder_opt.kinematics.workspace import plot_workspace_map, workspace_map

    monkeypatch.setitem(sys.modules, "matplotlib", None)  # as if it were not installed
    wmap = workspace_map(HydraulicShoulder(), resolution=3)
    with pytest.raises(PlottingUnavailable, match=r"shoulder_opt\[plot\]"):
        plot_workspace_map(wmap, tmp_path / "x.png")
    assert main(["workspace", "--resolution", "3", "--out", str(tmp_path / "x.png")]) == 2
    assert "pip install" in capsys.readouterr().err

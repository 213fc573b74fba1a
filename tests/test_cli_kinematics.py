"""The kinematics sub-commands print what the library computes and fail cleanly on bad input."""

import re
from pathlib import Path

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


_L = [str(x) for x in reference_lengths(np.radians([10, -5, 20]))]


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["fk", *_L, "--pose", "1", "2", "3"], "--pose: used only by the noise study"),
        (["fk", *_L, "--samples", "5", "--seed", "2"], "--samples, --seed: used only by the noise study"),
        (["fk", *_L, "--sigma", "1e-4"], "--sigma: used only by the least squares (--lsq)"),
        (["fk", *_L, "--lsq", "--tol", "1e-3"], "--tol: the closed form's branch bound"),
        (["fk", *_L, "--noise", "1e-4", "--pose", "1", "2", "3"], "drop the measured lengths"),
        (["fk", "--noise", "1e-4", "--pose", "1", "2", "3", "--sigma", "1e-4"], "--sigma: the noise study's"),
        (["estimate", "--lengths", *_L, "--pose", "1", "2", "3"], "--pose: used only by the noise study"),
        (["estimate", "--noise", "1e-4", "--pose", "1", "2", "3", "--lengths", *_L], "drop the measured lengths"),
        (["workspace", "--no-plot", "--out", "elsewhere.png"], "--out: the PNG's path, and --no-plot writes none"),
    ],
)
def test_options_a_mode_would_ignore_are_refused(argv, message, capsys):
    assert main(argv) == 2
    captured = capsys.readouterr()
    assert message in captured.err and captured.out == ""


def test_the_options_of_each_mode_still_run(capsys):
    for argv in (
        ["fk", *_L, "--tol", "1e-3"],
        ["fk", *_L, "--lsq", "--sigma", "1e-4"],
        ["fk", "--noise", "1e-4", "--pose", "1", "2", "3", "--samples", "20", "--seed", "3"],
        ["estimate", "--lengths", *_L, "--sigma", "1e-4"],
    ):
        assert main(argv) == 0, argv
    assert "std [deg]" in capsys.readouterr().out


@pytest.mark.parametrize(
    "argv",
    [
        ["ik", "40", "0", "0"],
        ["jacobian", "40", "0", "0"],
        ["allocate", "--angles", "40", "0", "0", "--torque", "1", "0", "0"],
    ],
)
def test_every_pose_command_warns_outside_the_workspace(argv, capsys):
    """ik warned of a pose outside the 30 deg workspace box; jacobian and allocate printed their
    numbers without a word. Inside the box none of them warns."""
    assert main(argv) == 0
    assert "warning: outside the workspace |theta| <= 30.0 deg" in capsys.readouterr().out
    inside = [a if a != "40" else "20" for a in argv]
    assert main(inside) == 0
    assert "warning" not in capsys.readouterr().out


def test_workspace_prints_the_path_it_wrote(tmp_path, capsys):
    """``--out DIR/ws3``: matplotlib wrote ws3.png while the CLI printed ``wrote DIR/ws3``."""
    assert main(["workspace", "--resolution", "3", "--out", str(tmp_path / "ws3")]) == 0
    png = tmp_path / "ws3.png"
    assert f"wrote {png}" in capsys.readouterr().out
    assert png.stat().st_size > 1000 and not (tmp_path / "ws3").exists()
    (tmp_path / "dir").mkdir()
    with pytest.raises(SystemExit) as exc:  # a directory is refused, not taken for dir.png
        main(["workspace", "--resolution", "3", "--out", str(tmp_path / "dir")])
    assert exc.value.code == 2 and "is a directory, expected a file path" in capsys.readouterr().err


def test_workspace_refuses_a_suffix_other_than_png(tmp_path, capsys):
    """``--out w.txt`` was a matplotlib ValueError traceback after the whole map was computed."""
    with pytest.raises(SystemExit) as exc:
        main(["workspace", "--resolution", "3", "--out", str(tmp_path / "w.txt")])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "argument --out: expected a .png path" in err and "w.txt" in err
    assert not list(tmp_path.iterdir())


def test_save_figure_returns_the_path_written_and_refuses_an_unknown_format(tmp_path):
    from shoulder_opt._plotting import pyplot, save_figure
    from shoulder_opt.errors import InputError

    plt = pyplot()
    assert save_figure(plt.figure(), tmp_path / "a") == tmp_path / "a.png"
    assert (tmp_path / "a.png").is_file()
    assert save_figure(plt.figure(), str(tmp_path / "b.svg")) == tmp_path / "b.svg"
    with pytest.raises(InputError, match=r"suffix '\.txt' is not an image format \(supported: .*\.png"):
        save_figure(plt.figure(), tmp_path / "c.txt")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.png", "b.svg"]
    assert not plt.get_fignums()  # every figure closed, the refused one too


def _readme_commands(*names: str) -> list[list[str]]:
    """The argv of each ``shoulder-opt NAME ...`` of the README's command table (``NAME`` in
    ``names``), once with its ``[optional]`` parts and once without."""
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    table = readme[readme.index("## Command line") :].split("\n\n", 2)[1]
    found = []
    for row in table.splitlines():
        first_cell = row.split(" | ")[0]
        for text in re.findall(r"`([^`]*)`", first_cell):
            text = text.removeprefix("shoulder-opt ")
            if text.split()[:1] and text.split()[0] in names:
                found += [text.replace("[", "").replace("]", ""), re.sub(r"\s*\[[^]]*\]", "", text)]
    return [text.split() for text in dict.fromkeys(found)]


def test_the_readme_kinematics_commands_run_as_written(capsys):
    """The README's ``fk ... [--noise S --pose ...]`` was refused as written (the noise study
    simulates its lengths: drop the measured ones)."""
    commands = _readme_commands("ik", "fk", "jacobian", "estimate")
    fk = [argv for argv in commands if argv[0] == "fk"]
    assert any("--lsq" in argv for argv in fk) and any("--noise" in argv for argv in fk), commands
    for argv in commands:
        assert "..." not in argv and main(argv) == 0, argv
    assert "error" not in capsys.readouterr().err


@pytest.mark.parametrize(
    ("lengths", "message"),
    [
        (
            ["0.15", "0.4", "0.15", "0.4"],
            "within --tol 1e-06 m (inconsistent or noisy lengths: raise --tol or use --lsq)",
        ),
        (["1", "1", "1", "1"], "miss the lengths by more than --tol 1e-06 m"),
    ],
)
def test_fk_advice_names_the_cli_options(lengths, message, capsys):
    """It advised "raise tol or use forward_kinematics_lsq", the library's names."""
    assert main(["fk", *lengths]) == 2
    err = capsys.readouterr().err
    assert message in err and "forward_kinematics_lsq" not in err and "tol =" not in err


@pytest.mark.parametrize("command", [["estimate", "--lengths"], ["fk", "--lsq"]])
def test_the_least_squares_warns_of_lengths_that_fit_no_pose(command, capsys):
    """``estimate --lengths 1 1 1 1`` printed 0 0 180 deg, a 0.657 m residual and "converged: True"
    without a word (fk's closed form refuses such lengths or prints OUTSIDE)."""
    assert main([*command, "1", "1", "1", "1"]) == 0
    out = capsys.readouterr().out
    assert "warning: outside the workspace |theta| <= 30.0 deg (by 150 deg)" in out
    assert "warning: a leg is outside the stroke [0.15, 0.4] m" in out
    assert "warning: residual 6.573e-01 m above 0.001 m (1 mm): these lengths fit no pose" in out
    # consistent lengths inside the stroke and the workspace: no warning, with or without --sigma
    assert main([*command, *_L]) == 0 and main([*command, *_L, "--sigma", "1e-4"]) == 0
    assert "warning" not in capsys.readouterr().out


def test_the_residual_warning_scales_with_sigma(capsys):
    lengths = [str(float(x) + d) for x, d in zip(_L, [2e-4, -2e-4, 2e-4, -2e-4], strict=True)]
    assert main(["estimate", "--lengths", *lengths]) == 0
    assert "warning" not in capsys.readouterr().out  # under 1 mm
    assert main(["estimate", "--lengths", *lengths, "--sigma", "1e-5"]) == 0
    assert "above 5e-05 m (5 * --sigma): these lengths fit no pose" in capsys.readouterr().out

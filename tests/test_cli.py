"""The ``shoulder-opt`` command line as a whole: version, help on every option, leg numbers 1..4."""

import argparse
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import shoulder_opt
from shoulder_opt.cli import build_parser, main, track
from shoulder_opt.simulation import ClosedLoopSimulation


def _walk(parser: argparse.ArgumentParser, path: str = "shoulder-opt"):
    """(command path, action) of every argument of ``parser`` and its sub-commands."""
    for action in parser._actions:  # argparse has no public accessor for its arguments
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _walk(sub, f"{path} {name}")
        else:
            yield path, action


def test_every_option_of_every_subcommand_has_help():
    actions = list(_walk(build_parser()))
    commands = {p for p, _ in actions}
    assert {"shoulder-opt track", "shoulder-opt bench", "shoulder-opt allocate", "shoulder-opt fk"} <= commands
    missing = [f"{p}: {a.option_strings or a.dest}" for p, a in actions if not (a.help and a.help.strip())]
    assert not missing, f"options without help text: {missing}"


def test_version_prints_the_package_version(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.strip() == f"shoulder-opt {shoulder_opt.__version__}"


def test_help_says_legs_count_from_one(capsys):
    for cmd in ("track", "allocate"):
        with pytest.raises(SystemExit):
            main([cmd, "--help"])
        assert "legs numbered 1..4" in " ".join(capsys.readouterr().out.split())  # help is wrapped


@pytest.mark.parametrize(
    "argv",
    [
        ["ik", "nan", "0", "0"],
        ["jacobian", "0", "inf", "0"],
        ["allocate", "--angles", "0", "nan", "0", "--torque", "1", "0", "0"],
        ["fk", "0.3", "0.3", "0.3", "0.3", "--noise", "1e-4", "--pose", "nan", "0", "0"],
        ["track", "--amplitude", "nan"],
    ],
)
def test_non_finite_degrees_are_usage_errors_in_degrees(argv, capsys):
    """Angles come in degrees at the CLI: a NaN or inf is refused there, not by the library in
    radians (the message said "[rad]" of a value typed in degrees)."""
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "expected a finite number" in err and "[rad]" not in err


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["track", "--amplitude", "-20"], "argument --amplitude: expected a number >= 0 deg, got '-20'"),
        (["track", "--noise", "10"], "argument --noise: expected a number in [0, 1] m, got '10'"),
        (["track", "--noise=-1e-4"], "argument --noise: expected a number in [0, 1] m"),
    ],
)
def test_track_checks_amplitude_and_noise_in_its_own_units(argv, message, capsys):
    """Regression: ``--amplitude -20`` was refused by the library as "-0.349 [rad]" and ``--noise
    10`` as "sigma must be ...": the CLI's option names and units now, before anything runs."""
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert message in err and "[rad]" not in err and "sigma" not in err


@pytest.mark.parametrize(
    "argv",
    [
        ["track", "--fail-leg", "0"],
        ["track", "--fail-leg", "5"],
        ["track", "--fail-leg", "x"],
        ["allocate", "--angles", "0", "0", "0", "--torque", "1", "0", "0", "--failed", "0"],
        ["allocate", "--angles", "0", "0", "0", "--torque", "1", "0", "0", "--failed", "2", "5"],
    ],
)
def test_out_of_range_legs_are_usage_errors(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "1..4" in err and ("--fail-leg" in err or "--failed" in err)


def test_track_fail_leg_four_locks_the_last_leg(monkeypatch, capsys):
    results = []

    class Recording(ClosedLoopSimulation):
        def run(self, duration):
            results.append(super().run(duration))
            return results[-1]

    monkeypatch.setattr(track, "ClosedLoopSimulation", Recording)
    assert (
        main(
            [
                "track",
                "--duration",
                "0.1",
                "--horizon",
                "5",
                "--fail-leg",
                "4",
                "--fail-mode",
                "stuck",
                "--fail-time",
                "0.03",
            ]
        )
        == 0
    )
    assert "leg 4 (of 1..4) stuck" in capsys.readouterr().out
    res = results[0]
    after = res.times > 0.03 + 1e-9
    # a stuck leg keeps its length (up to the plant's first-order integration): of the four legs, the
    # last one (library index 3) is the one that hardly moves after the failure
    moved = np.abs(res.lengths[after] - res.lengths[after][0]).max(axis=0)
    assert int(np.argmin(moved)) == 3
    assert moved[3] < 0.05 * moved[:3].max()


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--payload", "7"], "--payload: used only by --plant mujoco, not by --plant kinematic"),
        (["--actuator-fault", "stuck", "--fault-leg", "2"], "--actuator-fault, --fault-leg: used only by"),
        (["--plant", "mujoco", "--fail-leg", "2"], "--fail-leg: used only by the kinematic plant"),
        (["--plant", "mujoco", "--controller", "nmpc", "--estimator", "filter"], "--controller, --estimator: used"),
        (["--plant", "mujoco", "--sensor-fault", "bias"], "--sensor-fault: used only by the kinematic plant"),
        (["--plant", "mujoco", "--max-iter", "50"], "--max-iter: used only by the kinematic plant"),
        (["--plant", "mujoco", "--relinearisations", "2"], "--relinearisations: used only by the kinematic plant"),
        (["--controller", "nmpc", "--relinearisations", "2"], "--relinearisations are for the QP MPC"),
        (["--fail-mode", "stuck"], "--fail-mode is used only with --fail-leg"),
        (["--fail-time", "2"], "--fail-time is used only with --fail-leg (--plant kinematic)"),
        (["--plant", "mujoco", "--fail-time", "2"], "--fail-time is used only with --actuator-fault (--plant mujoco)"),
        (["--sensor-fault-size", "0.01"], "--sensor-fault-size is used only with --sensor-fault"),
        (["--plant", "mujoco", "--fault-leg", "2"], "--fault-leg is used only with --actuator-fault"),
        (["--plant", "mujoco", "--leg-control", "independent", "--horizon", "10"], "--horizon: options of the"),
        (["--plant", "mujoco", "--fault-reaction", "hold"], "--fault-reaction is used only with --actuator-fault"),
        (
            "--plant mujoco --leg-control independent --actuator-fault limp --fault-leg 1 "
            "--fault-reaction hold".split(),
            "--fault-reaction: options of the allocation cascade",
        ),
        (["--fault-reaction", "hold"], "--fault-reaction: used only by --plant mujoco"),
        (["--trajectory", "book", "--amplitude", "5", "--period", "1"], "--amplitude, --period: used only by"),
        (["--fail-leg", "2", "--fail-time", "0.6"], "--fail-time 0.6 s is not within the run (--duration 0.6 s)"),
        (["--fail-leg", "2"], "--fail-time 1 s is not within the run"),
        (["--sensor-fault", "bias", "--sensor-fault-time", "2"], "--sensor-fault-time 2 s is not within the run"),
        (["--plant", "mujoco", "--actuator-fault", "limp", "--fault-leg", "2"], "--fail-time 1 s is not within"),
        (["--amplitude", "40"], "(--allow-outside accepts it; the controller clips)"),
        (["--plant", "mujoco", "--leg-control", "independent", "--solver", "daqp", "--dt", "0.02"], "--solver, --dt"),
    ],
)
def test_track_refuses_options_it_would_ignore(argv, message, monkeypatch, capsys):
    def never(*args, **kwargs):
        raise AssertionError("no run may start")

    monkeypatch.setattr(track, "ClosedLoopSimulation", never)
    monkeypatch.setattr(track.physical, "run_physical", never)
    assert main(["track", "--duration", "0.6", *argv]) == 2
    assert message in capsys.readouterr().err


def _refused_before_running(argv, monkeypatch, capsys) -> str:
    """Run ``shoulder-opt track argv`` with the simulations replaced by a failure: exit code 2, its stderr."""

    def never(*args, **kwargs):
        raise AssertionError("no run may start")

    monkeypatch.setattr(track, "ClosedLoopSimulation", never)
    monkeypatch.setattr(track.physical, "run_physical", never)
    assert main(["track", *argv]) == 2
    return capsys.readouterr().err


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--period", "0.01"], "--period 0.01 s must be longer than 2 * --dt (0.01 s) = 0.02 s"),
        (["--period", "1e-9"], "--period 1e-09 s must be longer than 2 * --dt"),
        (["--trajectory", "cone", "--period", "0.05", "--dt", "0.025"], "2 * --dt (0.025 s) = 0.05 s"),
        (["--plant", "mujoco", "--period", "0.02"], "--period 0.02 s must be longer than 2 * --dt"),
        (
            ["--plant", "mujoco", "--leg-control", "independent", "--period", "0.001"],
            "2 * the servos' control period (0.001 s)",
        ),
    ],
)
def test_track_refuses_a_period_the_samples_alias(argv, message, monkeypatch, capsys):
    """A period of dt (or 1e-9 s) put every sample on the reference's zero: RMS 0.000 deg, exit 0."""
    assert message in _refused_before_running(["--duration", "1", *argv], monkeypatch, capsys)


def test_track_accepts_a_period_just_above_two_samples(monkeypatch):
    def ran(*args, **kwargs):
        raise SystemExit("ran")

    monkeypatch.setattr(track, "ClosedLoopSimulation", ran)
    with pytest.raises(SystemExit, match="ran"):
        main(["track", "--duration", "1", "--period", "0.021"])


@pytest.mark.parametrize("duration", ["0.3", "0.5", "0.5005"])
def test_track_mujoco_refuses_a_duration_within_the_settle_time_before_running(duration, monkeypatch, capsys):
    """The physical summary's metrics start after SETTLE_TIME: it failed only after the whole run."""
    err = _refused_before_running(["--plant", "mujoco", "--duration", duration], monkeypatch, capsys)
    assert f"--duration {duration} s: with --plant mujoco it must exceed 0.5 s" in err
    assert "at least 0.501 s" in err


@pytest.mark.parametrize("kind", ["stuck", "dropout"])
def test_track_refuses_a_sensor_fault_size_the_fault_ignores(kind, monkeypatch, capsys):
    argv = ["--duration", "2", "--sensor-fault", kind, "--sensor-fault-size", "0.01"]
    err = _refused_before_running(argv, monkeypatch, capsys)
    assert f"--sensor-fault-size: unused by --sensor-fault {kind}" in err


def test_a_closed_standard_output_ends_the_command_quietly():
    """``shoulder-opt jacobian 10 -5 20 | head -1`` printed ``error: [Errno 32] Broken pipe``, exit
    code 2 (the BrokenPipeError taken for a bad path): now silent, exit code 1 (the Python docs'
    "Note on SIGPIPE"). Here the reader closes the pipe before the command writes anything."""
    package_root = str(Path(shoulder_opt.__file__).resolve().parents[1])
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [package_root, os.environ.get("PYTHONPATH")]))}
    proc = subprocess.Popen(
        [sys.executable, "-m", "shoulder_opt", "jacobian", "10", "-5", "20"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=env,
    )
    assert proc.stdout is not None and proc.stderr is not None
    proc.stdout.close()
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=300) == 1
    assert err == ""

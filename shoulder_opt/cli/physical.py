"""``shoulder-opt track --plant mujoco``: the physical closed loop (MuJoCo + hydraulics), summary,
JSON and plots. Registered as options of ``track`` by :func:`add_arguments`; :func:`run` is
called by ``cli/track.py`` when ``--plant mujoco``."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from shoulder_opt.cli import arguments
from shoulder_opt.cli.legs import LEG_HELP, leg_number, library_leg
from shoulder_opt.errors import ControlError
from shoulder_opt.simulation.cascade import FAULT_REACTIONS
from shoulder_opt.simulation.mujoco_model import MOUNTS
from shoulder_opt.simulation.physical import LEG_CONTROLS, PhysicalResult, PhysicalScenario, run_physical
from shoulder_opt.simulation.physical_plant import FAULT_KINDS, ActuatorFault

#: the physical-plant options of ``track``: flag -> argparse keywords
OPTIONS: dict[str, dict[str, Any]] = {
    "--plant": {
        "choices": ("kinematic", "mujoco"),
        "default": "kinematic",
        "help": "kinematic: leg-rate plant (default, fast); mujoco: rigid body + hydraulics (shoulder_opt[physics])",
    },
    "--payload": {"type": float, "default": 5.0, "metavar": "KG", "help": "mujoco: payload mass [kg] (default 5)"},
    "--payload-height": {
        "type": float, "default": 0.25, "metavar": "M", "help": "mujoco: payload height above C [m] (0.25)"
    },
    "--mount": {"choices": MOUNTS, "default": "floor", "help": "mujoco: base mounting (default floor)"},
    "--leg-control": {
        "choices": LEG_CONTROLS,
        "default": "allocation",
        "help": "mujoco: allocation cascade (default) or four independent leg-length servos",
    },
    "--pressure-noise": {
        "type": float, "default": 1e4, "metavar": "PA", "help": "mujoco: pressure-sensor noise std [Pa]"
    },
    "--actuator-fault": {
        "choices": FAULT_KINDS,
        "default": None,
        "help": "mujoco: actuator fault of --fault-leg at --fail-time (stuck, limp, leaking, sensor_bias)",
    },
    "--fault-leg": {
        "type": leg_number, "default": None, "metavar": "LEG", "help": f"mujoco: leg of --actuator-fault ({LEG_HELP})"
    },
    "--fault-reaction": {
        "choices": FAULT_REACTIONS,
        "default": "track",
        "help": "mujoco, allocation cascade: after detecting the fault, track the reference (the part the "
        "working legs reach; default) or hold the pose estimated at the detection",
    },
}  # fmt: skip

#: field of :class:`PhysicalScenario` -> attribute of the parsed ``track`` arguments
SCENARIO_ARGUMENTS = {
    "duration": "duration",
    "payload": "payload",
    "payload_height": "payload_height",
    "mount": "mount",
    "length_noise": "noise",
    "pressure_noise": "pressure_noise",
    "seed": "seed",
}
#: keyword of :func:`run_physical` -> attribute of the parsed ``track`` arguments
RUN_ARGUMENTS = {
    "leg_control": "leg_control",
    "mpc_dt": "dt",
    "horizon": "horizon",
    "fault_reaction": "fault_reaction",
}


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The physical-plant options of ``track`` (:data:`OPTIONS`)."""
    for flag, keywords in OPTIONS.items():
        p.add_argument(flag, **keywords)


def run(args: argparse.Namespace, trajectory: Any) -> int:
    """Run the physical closed loop for ``track`` (args of :func:`add_arguments` and of ``track``)."""
    fault = None
    if args.actuator_fault is not None:
        if args.fault_leg is None:
            raise ControlError("--actuator-fault needs --fault-leg LEG")
        fault = ActuatorFault(library_leg(args.fault_leg), args.actuator_fault, args.fail_time)
    scenario = PhysicalScenario(
        trajectory, fault=fault, **{key: getattr(args, name) for key, name in SCENARIO_ARGUMENTS.items()}
    )
    kwargs = {key: getattr(args, name) for key, name in RUN_ARGUMENTS.items()}
    res = run_physical(scenario, solver=args.solver or "osqp", **kwargs)
    s = res.summary()
    print(
        f"shoulder-opt track --plant mujoco: {args.trajectory}, {args.leg_control} leg control, payload "
        f"{args.payload:g} kg at {args.payload_height:g} m, {args.mount} mount"
        + (f", leg {args.fault_leg} (of 1..4) {args.actuator_fault} at {args.fail_time:g} s" if fault else "")
        + (f", {args.fault_reaction} after its detection" if fault and args.leg_control == "allocation" else "")
    )
    for key, value in s.items():
        if key == "actuator_fault_leg" and value is not None:
            value = f"{value + 1} (of 1..4)"
        elif key in ("cavitation_legs", "relief_legs"):  # the library's legs 0..3, the CLI's 1..4
            value = f"{[leg + 1 for leg in value]} (of 1..4)"
        print(f"  {key:24s} {value}")
    if args.json:
        arguments.write_json(s, args.json, ControlError)
        print(f"summary: {args.json}")
    if args.out:
        paths = plot_physical(res, Path(args.out))
        print("plots: " + ", ".join(str(p) for p in paths))
    return 0


def plot_physical(res: PhysicalResult, out: Path) -> list[Path]:
    """PNG plots of a physical run in ``out``: pressures (with supply / tank), allocated vs
    realised forces, internal force, valve commands, tracking error."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    t = res.times
    ps, pt = res.setup["supply_pressure"], res.setup["tank_pressure"]
    fig, ax = plt.subplots(4, 1, figsize=(9, 10), sharex=True)
    for i in range(4):
        ax[0].plot(t, res.pressures[:, i, 0] / 1e6, label=f"leg {i + 1} A")
        ax[0].plot(t, res.pressures[:, i, 1] / 1e6, "--", label=f"leg {i + 1} B")
        ax[1].plot(t, res.realised_forces[:, i], label=f"leg {i + 1} realised")
        if np.any(np.isfinite(res.allocated_forces[:, i])):
            ax[1].plot(t, res.allocated_forces[:, i], ":", label=f"leg {i + 1} allocated")
        ax[3].plot(t, res.commands[:, i], label=f"leg {i + 1}")
    ax[0].axhline(ps / 1e6, color="k", lw=0.8, label="supply")
    ax[0].axhline(pt / 1e6, color="grey", lw=0.8, label="tank")
    ax[0].set_ylabel("chamber pressure [MPa]")
    ax[1].set_ylabel("leg force [N]")
    ax[2].plot(t, res.internal_force, color="k")
    ax[2].set_ylabel("internal force n.f [N]")
    ax[3].set_ylabel("valve command [1]")
    ax[3].set_xlabel("time [s]")
    for a in ax:
        a.grid(True, alpha=0.3)
    ax[0].legend(fontsize=6, ncol=5)
    ax[1].legend(fontsize=6, ncol=4)
    ax[3].legend(fontsize=6, ncol=4)
    p1 = out / "physical_hydraulics.png"
    fig.tight_layout()
    fig.savefig(p1, dpi=110)
    plt.close(fig)
    fig, a = plt.subplots(figsize=(9, 3))
    a.plot(t, np.degrees(res.tracking_error))
    a.set_xlabel("time [s]")
    a.set_ylabel("tracking error [deg]")
    a.grid(True, alpha=0.3)
    p2 = out / "physical_tracking.png"
    fig.tight_layout()
    fig.savefig(p2, dpi=110)
    plt.close(fig)
    return [p1, p2]

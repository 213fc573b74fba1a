"""Speed benchmarks: the library against external peers, ratios measured in the same run.

Each module has ``run(out_dir, quick) -> SpeedReport`` writing ``<out_dir>/<name>[_quick].{md,json}``.
:data:`SPEED_SETS` maps the names of ``shoulder-opt bench --set`` to them.
"""

from collections.abc import Callable
from pathlib import Path

from shoulder_opt.bench.speed import (
    allocation,
    control_loop,
    estimation,
    forward_kinematics,
    kinematics,
    qp_layer,
)
from shoulder_opt.bench.speed.timing import SpeedReport

#: ``--set`` name -> ``run(out_dir, quick)``
SPEED_SETS: dict[str, Callable[[Path, bool], SpeedReport]] = {
    "kinematics": kinematics.run,
    "fk": forward_kinematics.run,
    "allocation-speed": allocation.run,
    "loop": control_loop.run,
    "qp-layer": qp_layer.run,
    "estimation": estimation.run,
}

__all__ = ["SPEED_SETS", "SpeedReport"]

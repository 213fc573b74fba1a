"""Closed-loop scenario 'noise' (see shoulder_opt.simulation.scenarios): run, print, plot.

Usage: python examples/track_noise.py [OUT_DIR]   (default out/track_noise)
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from shoulder_opt.simulation import make_scenario  # noqa: E402
from shoulder_opt.simulation.plots import plot_result  # noqa: E402

out = Path(sys.argv[1] if len(sys.argv) > 1 else "out/track_noise")
sim = make_scenario("noise")  # TrackingMPC (osqp, N = 20, dt = 10 ms) on a figure-eight
result = sim.run(3.0)  # 300 control samples
print(result.format_summary())  # tracking error, constraint margins, step times
print("plots:", *plot_result(result, out))

"""No control-rate call compiles or loads a numba kernel: constructors (or ``warm_up()``) do, also
for copies and pickles of the controllers and the robot.

Checked in a fresh interpreter (in this process other tests have loaded every kernel already): a
spy on numba's dispatcher records every compile-or-load-from-cache after the objects are built, and
the first per-sample calls must trigger none.
"""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

SCRIPT = r"""
import copy
import pickle

import numpy as np
from numba.core import dispatcher
from shoulder_opt import HydraulicShoulder
from shoulder_opt.allocation import ForceAllocator
from shoulder_opt.estimation import OrientationEstimator, OrientationFilter
from shoulder_opt.mpc import TrackingMPC

robot = HydraulicShoulder()
robot.warm_up()
objects = {
    "mpc_sparse": TrackingMPC(robot),
    "mpc_condensed": TrackingMPC(robot, formulation="condensed"),
    "mpc_proxqp": TrackingMPC(robot, solver="proxqp"),
    "allocator": ForceAllocator(robot),
    "allocator_qp": ForceAllocator(robot, solver="osqp"),
    "estimator": OrientationEstimator(robot),
    "filter": OrientationFilter(robot),
}
loaded = []
original = dispatcher.Dispatcher._compile_for_args


def spy(self, *args, **kwargs):
    loaded.append(f"{self.py_func.__module__}.{self.py_func.__name__}")
    return original(self, *args, **kwargs)


# copies and pickles made before the spy: their first calls must not compile or load either (a
# pickled read-only array comes back writable, which numba would compile as another type)
twins = {
    "robot": pickle.loads(pickle.dumps(robot)),
    "estimator": copy.deepcopy(objects["estimator"]),
    "estimator_pickled": pickle.loads(pickle.dumps(objects["estimator"])),
    "filter": copy.deepcopy(objects["filter"]),
    "filter_pickled": pickle.loads(pickle.dumps(objects["filter"])),
    "allocator": copy.copy(objects["allocator"]),
}
dispatcher.Dispatcher._compile_for_args = spy
angles = np.radians([5.0, -3.0, 8.0])
ref = np.tile(angles, (21, 1))
lengths = robot.inverse_kinematics(angles)
for key in ("mpc_sparse", "mpc_condensed", "mpc_proxqp"):
    objects[key].step(angles, ref)
for key in ("allocator", "allocator_qp"):
    objects[key].solve(angles, np.array([5.0, -3.0, 2.0]))
    objects[key].solve_jacobian(robot.jacobian(angles), np.array([5.0, -3.0, 2.0]))
objects["estimator"].update(lengths)
objects["filter"].update(lengths)
objects["filter"].update(lengths, omega=np.zeros(3))
robot.forward_kinematics(lengths)
robot.forward_kinematics_lsq(lengths)
robot.jacobian(angles)
for key in ("estimator", "estimator_pickled"):
    twins[key].update(lengths)
for key in ("filter", "filter_pickled"):
    twins[key].update(lengths)
    twins[key].update(lengths, omega=np.zeros(3))
twins["allocator"].solve(angles, np.array([5.0, -3.0, 2.0]))
twin = twins["robot"]
twin.forward_kinematics(lengths), twin.forward_kinematics_lsq(lengths)
twin.jacobian(angles), twin.inverse_kinematics(angles)
print(",".join(loaded))
"""


def test_first_control_steps_compile_nothing():
    out = subprocess.run(
        [sys.executable, "-c", SCRIPT], capture_output=True, text=True, cwd=ROOT, check=True, timeout=600
    ).stdout.strip()
    assert out == "", f"kernels compiled or loaded inside a control-rate call: {out}"


LOOP_SCRIPT = r"""
import math

import numpy as np
from numba.core import dispatcher

from shoulder_opt import HydraulicShoulder
from shoulder_opt.allocation import ForceAllocator
from shoulder_opt.dynamics import PlatformDynamics
from shoulder_opt.mpc import TrackingMPC
from shoulder_opt.simulation import ClosedLoopSimulation
from shoulder_opt.simulation.mujoco_model import MujocoShoulder
from shoulder_opt.simulation.physical_plant import PhysicalPlant
from shoulder_opt.simulation.servos import IndependentServos
from shoulder_opt.trajectories import FigureEightTrajectory

robot = HydraulicShoulder()
traj = FigureEightTrajectory(math.radians(20), 4.0)
dynamics = PlatformDynamics()
sim = ClosedLoopSimulation(robot, traj, TrackingMPC(robot), allocator=ForceAllocator(robot), dynamics=dynamics)
plant = PhysicalPlant(MujocoShoulder(robot, PlatformDynamics()), initial_forces=[300.0] * 4)
servos = IndependentServos(robot, traj)
loaded = []
original = dispatcher.Dispatcher._compile_for_args


def spy(self, *args, **kwargs):
    loaded.append(f"{self.py_func.__module__}.{self.py_func.__name__}")
    return original(self, *args, **kwargs)


dispatcher.Dispatcher._compile_for_args = spy
sim.run(0.05)
for k in range(3):
    lengths, pressures = plant.measure()
    plant.advance(servos.update(k * 1e-3, lengths, pressures).command, 1e-3)
print(",".join(loaded))
"""


def test_closed_loops_load_nothing_in_their_samples():
    """The kinematic loop with allocation and the physical plant under the servos: every kernel a
    sample calls is loaded by the constructors (three were not: the torque kernel, the plant's
    angles, the hydraulics' advance; on a cold cache each compiled inside the first samples, 1.7 s)."""
    out = subprocess.run([sys.executable, "-c", LOOP_SCRIPT], capture_output=True, text=True, cwd=ROOT, check=True)
    assert out.stdout.strip() == "", f"loaded inside the loop: {out.stdout.strip()}"

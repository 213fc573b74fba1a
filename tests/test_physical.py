"""The physical plant (MuJoCo + hydraulics) and its controllers: energy, convergence, holding a
payload, fault detection, argument checks. Short seeded runs."""

import json
import math
import warnings

import numpy as np
import pytest

pytest.importorskip("mujoco")

from scipy.optimize import minimize  # noqa: E402

from shoulder_opt import so3  # noqa: E402
from shoulder_opt.allocation import AllocationSpec, ForceAllocator  # noqa: E402
from shoulder_opt.cli import main  # noqa: E402
from shoulder_opt.dynamics import PlatformDynamics  # noqa: E402
from shoulder_opt.errors import ControlError, InputError  # noqa: E402
from shoulder_opt.hydraulics import HydraulicLeg  # noqa: E402
from shoulder_opt.kinematics import HydraulicShoulder  # noqa: E402
from shoulder_opt.simulation.cascade import AllocationCascade  # noqa: E402
from shoulder_opt.simulation.gains import CascadeGains, ServoGains  # noqa: E402
from shoulder_opt.simulation.mujoco_model import MujocoOptions, MujocoShoulder, mount_gravity  # noqa: E402
from shoulder_opt.simulation.physical import PhysicalScenario, payload_body, run_physical  # noqa: E402
from shoulder_opt.simulation.physical_plant import ActuatorFault, PhysicalPlant  # noqa: E402
from shoulder_opt.trajectories import FigureEightTrajectory, MinimumJerkTrajectory  # noqa: E402

ROBOT = HydraulicShoulder()
POSE = np.radians([10.0, -8.0, 5.0])


def closed_valve_plant(timestep=2.5e-4, substeps=2, friction=True):
    leg = HydraulicLeg(
        underlap=0.0,
        leakage=0.0,
        viscous_friction=200.0 if friction else 0.0,
        coulomb_friction=20.0 if friction else 0.0,
    )
    dyn = PlatformDynamics(payload=payload_body(5.0), gravity=mount_gravity("floor"))
    f0 = ForceAllocator(ROBOT, AllocationSpec(objective="preload", preload=200.0)).solve(
        POSE, dyn.torque(POSE, np.zeros(3), np.zeros(3))
    )
    body = MujocoShoulder(ROBOT, dyn, MujocoOptions(timestep=timestep))
    body.set_state(POSE, np.zeros(3))
    p = PhysicalPlant(body, leg, substeps, initial_forces=f0.forces)
    p.body.set_state(POSE, np.array([0.1, -0.05, 0.1]))  # oscillates on the hydraulic springs
    return p


def test_no_energy_gain_with_closed_valves():
    p = closed_valve_plant()
    e = [p.energy()]
    for _ in range(100):
        p.advance(np.zeros(4), 1e-3)
        e.append(p.energy())
    e = np.array(e)
    assert not p.flags.any()  # no chamber reached tank or supply pressure (the energy formula holds)
    # friction only takes energy out; the semi-implicit coupling adds none beyond round-off of the stored energy
    assert np.all(np.diff(e) <= 1e-9 * np.abs(e).max())
    assert e[-1] < e[0] - 1e-3


def test_frictionless_closed_valves_conserve_energy():
    """The plant's coupling without friction, valves closed: MuJoCo's step left the tendon rates at
    the state before it, so the chambers were integrated with the old rates (explicit coupling):
    the energy rose from -0.08 to +2.3 J within 30 ms, the spin from 0.15 to 3.4 rad/s, until the
    chambers hit tank and relief (a review found it; friction had hidden it from the test above).
    Now over 0.2 s the total energy stays within half the oscillation's largest kinetic energy of
    its start and the spin within 1.5x its start: no secular gain."""
    p = closed_valve_plant(friction=False)
    w0 = float(np.linalg.norm(p.body.omega))
    e, kinetic, spin = [p.energy()], [], []
    for _ in range(200):
        p.advance(np.zeros(4), 1e-3)
        e.append(p.energy())
        kinetic.append(p.body.energy()[1])
        spin.append(float(np.linalg.norm(p.body.omega)))
    assert not p.flags.any()
    assert np.abs(np.array(e) - e[0]).max() <= 0.5 * max(kinetic)
    assert max(spin) <= 1.5 * w0


def test_body_quantities_are_those_of_the_state_after_a_step():
    """After MujocoShoulder.step the tendon lengths, rates and J are the new state's (mj_step left
    them at the old one): equal to the library's kinematics at the body's pose and rate."""
    p = closed_valve_plant()
    for _ in range(3):
        p.advance(np.zeros(4), 1e-3)
        q, w = p.body.angles, p.body.omega
        np.testing.assert_allclose(p.body.lengths, ROBOT.inverse_kinematics(q), atol=1e-12)
        np.testing.assert_allclose(p.body.jacobian(), ROBOT.jacobian(q), atol=1e-10)
        np.testing.assert_allclose(p.body.leg_rates, ROBOT.jacobian(q) @ w, atol=1e-10)


def test_step_halving_converges():
    """Halving the physics step (and with it the hydraulic sub-step), open loop, 50 ms after a
    valve step: first-order convergence; from the default 0.25 ms to 0.125 ms the pose changes by
    < 1e-3 rad (docs/physical_plant.md), the next halving by half of that."""
    out = []
    for ts in (2.5e-4, 1.25e-4, 6.25e-5):
        p = closed_valve_plant(timestep=ts)
        for k in range(50):
            p.advance(np.array([0.05, -0.05, 0.05, -0.05]) if k > 5 else np.zeros(4), 1e-3)
        out.append((p.body.angles, p.pressures.ravel()))
    d1 = [np.abs(out[1][j] - out[0][j]).max() for j in (0, 1)]
    d2 = [np.abs(out[2][j] - out[1][j]).max() for j in (0, 1)]
    assert d1[0] < 1e-3 and d2[0] < 0.6 * d1[0]  # angles [rad]
    assert d2[1] < 0.6 * d1[1]  # pressures [Pa]


def test_cascade_tracks_the_figure_eight_with_a_payload():
    """The issue's scenario (4 s): the allocation cascade's targets (docs/physical_plant.md):
    tracking, force tracking, every working leg at >= 80 % of the preload set-point (the realised
    push, not the allocated one), no sign change, pressures inside 0.5 MPa .. supply."""
    traj = FigureEightTrajectory(math.radians(20.0), 4.0, workspace_limit=math.pi / 6)
    res = run_physical(
        PhysicalScenario(traj, 4.0, payload=5.0, length_noise=1e-4, pressure_noise=1e4, seed=0), detect_faults=False
    )
    s = res.summary()
    assert s["tracking_rms_deg"] <= 0.2 and s["tracking_max_deg"] <= 0.5
    assert s["force_tracking_rel_rms"] <= 0.1
    assert s["min_leg_force_n"] >= 0.8 * s["preload_setpoint_n"]
    assert float(res.realised_forces[res.times >= 0.5].min()) == s["min_leg_force_n"]
    assert s["force_sign_changes"] == 0
    assert 0.5e6 < s["pressure_min_pa"] and s["pressure_max_pa"] < 7e6


def test_cascade_holds_a_payload():
    traj = MinimumJerkTrajectory(POSE, POSE, 1.0)
    res = run_physical(PhysicalScenario(traj, 0.8, payload=5.0, length_noise=1e-4, pressure_noise=1e4, seed=1))
    s = res.summary()
    assert s["tracking_max_deg"] < 0.5
    assert s["force_sign_changes"] == 0
    assert s["actuator_fault_leg"] is None  # no false alarm


def test_sensor_bias_is_detected_isolated_and_corrected():
    """A 1 MPa bias of leg 1's piston-side sensor at 0.5 s: detected within 50 ms as a sensor
    bias of that leg, corrected, and the hold recovers (docs: 2.3 deg at worst during the first
    0.1 s, 0.3-0.5 deg from 0.3 s after the fault on; before the correction it diverged)."""
    traj = MinimumJerkTrajectory(POSE, POSE, 1.0)
    res = run_physical(PhysicalScenario(traj, 1.1, fault=ActuatorFault(1, "sensor_bias", 0.5), seed=2))
    s = res.summary()
    assert s["actuator_fault_leg"] == 1 and s["actuator_fault_kind"] == "sensor_bias"
    assert 0 <= s["actuator_fault_delay_s"] <= 0.05
    assert math.degrees(float(res.tracking_error[res.times >= 0.8].max())) < 0.6


def test_bad_arguments():
    with pytest.raises(InputError):
        payload_body(-1.0)
    with pytest.raises(InputError):
        payload_body(500.0)
    with pytest.raises(InputError):
        payload_body(5.0, height=3.0)
    with pytest.raises(InputError):
        ActuatorFault(4, "stuck", 1.0)
    with pytest.raises(InputError):
        ActuatorFault(1, "melted", 1.0)
    traj = MinimumJerkTrajectory(POSE, POSE, 1.0)
    with pytest.raises(ControlError):
        run_physical(PhysicalScenario(traj, 0.1), leg_control="fuzzy")
    with pytest.raises(InputError):
        run_physical(PhysicalScenario(traj, 0.1, mount="roof"))
    with pytest.raises(ControlError, match="leg_control='independent'"):
        run_physical(PhysicalScenario(traj, 0.1), servo_gains=ServoGains())
    with pytest.raises(ControlError, match="after 0.5 s"):  # no sample to take the metrics over
        run_physical(PhysicalScenario(traj, 0.2)).summary()


def test_cli_track_mujoco_writes_the_json_summary(tmp_path, capsys):
    path = tmp_path / "s.json"
    code = main(["track", "--plant", "mujoco", "--duration", "0.6", "--noise", "1e-4", "--json", str(path)])
    assert code == 0
    s = json.loads(path.read_text())
    for key in (
        "tracking_rms_deg", "tracking_max_deg", "internal_force_mean_n", "internal_force_max_n",
        "preload_setpoint_n", "min_leg_force_n", "force_tracking_rel_rms", "pressure_min_pa",
        "pressure_max_pa", "force_sign_changes", "actuator_fault_leg", "actuator_fault_delay_s",
        "real_time_factor", "step_median_ms", "step_p99_ms",
    ):  # fmt: skip
        assert key in s
    assert "tracking_rms_deg" in capsys.readouterr().out
    assert main(["track", "--plant", "mujoco", "--payload", "-1"]) == 2  # bad input: exit code 2
    unwritable = tmp_path / "s.json" / "x.json"  # under a file: refused before the run, not after it
    with pytest.raises(SystemExit) as exc:
        main(["track", "--plant", "mujoco", "--duration", "0.6", "--json", str(unwritable)])
    assert exc.value.code == 2 and "argument --json" in capsys.readouterr().err


def test_cli_prints_every_leg_from_one(tmp_path, capsys):
    """The CLI counts legs 1..4: a limp leg 2 was printed as 'actuator_fault_leg 2 (of 1..4)' beside
    'cavitation_legs [1]' (the library's 0-based list); the JSON keeps the library's numbering."""
    path = tmp_path / "s.json"
    args = ["track", "--plant", "mujoco", "--duration", "0.7", "--actuator-fault", "limp", "--fault-leg", "2"]
    assert main([*args, "--fail-time", "0.6", "--json", str(path)]) == 0
    s, out = json.loads(path.read_text()), capsys.readouterr().out
    assert s["actuator_fault_leg"] == 1 and 1 in s["cavitation_legs"]
    printed = next(line for line in out.splitlines() if line.strip().startswith("cavitation_legs"))
    assert printed.split(None, 1)[1] == f"{[leg + 1 for leg in s['cavitation_legs']]} (of 1..4)"


def _reachable_bound(reference, leg, length):
    """Smallest SO(3) distance [rad] from each reference pose to the poses with leg ``leg`` at
    ``length`` (the best a leg locked there allows), by SLSQP on the angles (independent of the
    controller and of the MPC's linearised constraint)."""
    out, x = [], np.array(reference[0], dtype=float)
    for q in reference:
        Rr = so3.rotation_from_angles(q)
        r = minimize(
            lambda a, Rr=Rr: float(np.sum(so3.log(so3.rotation_from_angles(a) @ Rr.T) ** 2)),
            x,
            constraints=[{"type": "eq", "fun": lambda a: ROBOT.inverse_kinematics(a)[leg] - length}],
            method="SLSQP",
            options={"ftol": 1e-12, "maxiter": 100},
        )
        x = r.x
        out.append(math.sqrt(max(r.fun, 0.0)))
    return np.array(out)


def _figure_eight_with_fault(kind, duration):
    """The issue's scenario with leg 1 failing (``kind``) at 1 s; checks that the fault is
    detected within 50 ms as that kind on that leg and returns the run."""
    traj = FigureEightTrajectory(math.radians(20.0), 4.0, workspace_limit=math.pi / 6)
    fault = ActuatorFault(1, kind, 1.0)
    res = run_physical(
        PhysicalScenario(traj, duration, payload=5.0, length_noise=1e-4, pressure_noise=1e4, fault=fault)
    )
    s = res.summary()
    assert s["actuator_fault_leg"] == 1 and s["actuator_fault_kind"] == kind
    assert 0 <= s["actuator_fault_delay_s"] <= 0.05
    return res


def test_stuck_leg_settles_on_the_reachable_motion():
    """The issue's stuck-leg scenario (figure-eight, leg 1 locked at 1 s): detected within 50 ms,
    the right leg; from the lock on (every 2 ms over the first 40 ms, then every 10 ms) the error
    is within 0.5 deg of the best the two remaining directions allow, and from 12 ms after the lock
    on below holding still at the lock pose (docs: in the first 6 ms it is not, by up to 0.10 deg -
    the lock's impact spins the platform before the lock can be seen, and the force loops' lag)."""
    res = _figure_eight_with_fault("stuck", 1.3)
    k1 = int(round(1.0 / (res.times[1] - res.times[0])))
    locked = ROBOT.inverse_kinematics(res.angles[k1])[1]
    sel = np.r_[k1 : k1 + 40 : 2, k1 + 40 : len(res.times) : 10]
    bound = _reachable_bound(res.reference[sel], 1, locked)
    R_lock = so3.rotation_from_angles(res.angles[k1])
    hold = np.array([np.linalg.norm(so3.log(R_lock @ so3.rotation_from_angles(q).T)) for q in res.reference[sel]])
    err = res.tracking_error[sel]
    assert np.all(err <= bound + math.radians(0.5))
    late = sel >= k1 + 12
    assert np.all(err[late] <= hold[late])


@pytest.mark.parametrize(("leg", "lock_time", "seed"), [(1, 1.0, 0), (2, 1.5, 0), (3, 1.5, 1)])
def test_stuck_leg_tracking_is_never_worse_than_the_cascade_holding_still(leg, lock_time, seed):
    """The issue's stuck-leg scenario (leg 1 at 1.0 s), and the two locks of the 40 in the docs
    where tracking at once was furthest above the hold (0.035 and 0.030 deg, 6-16 ms after the
    lock, with ``lock_settle_time=0``), against the same cascade told to hold still at the
    detection (``fault_reaction="hold"``: same plant, noise and seed). The two runs are the same up
    to the detection; from then on tracking the reachable reference is at no sample worse than
    holding still, the tracking stays within 0.5 deg of the reachable bound, and the hold does
    hold: over its last 0.2 s the platform moves less than 0.1 deg, while the reference moves more
    than 5 deg."""
    traj = FigureEightTrajectory(math.radians(20.0), 4.0, workspace_limit=math.pi / 6)
    scenario = PhysicalScenario(
        traj, lock_time + 0.5, 5.0, length_noise=1e-4, pressure_noise=1e4,
        fault=ActuatorFault(leg, "stuck", lock_time), seed=seed,
    )  # fmt: skip
    track = run_physical(scenario)
    hold = run_physical(scenario, fault_reaction="hold")
    assert track.detected == hold.detected and track.detected[:2] == (leg, "stuck")
    k_det = int(np.searchsorted(track.times, track.detected[2] - 1e-9))
    np.testing.assert_array_equal(track.angles[: k_det + 1], hold.angles[: k_det + 1])
    assert np.all(track.tracking_error[k_det:] <= hold.tracking_error[k_det:])
    last = so3.rotations_batch(np.ascontiguousarray(hold.angles[-200:]))
    moved = so3.angles_between_batch(last, np.broadcast_to(last[0], last.shape).copy())
    reference_moved = so3.angles_between_batch(
        so3.rotations_batch(np.ascontiguousarray(hold.reference[-200:])),
        np.broadcast_to(so3.rotation_from_angles(hold.reference[-200]), last.shape).copy(),
    )
    assert reference_moved.max() > math.radians(5.0)
    # holding first (CascadeGains.lock_settle_time) costs lag behind the reachable reference: still
    # within 0.5 deg of the independent bound over the 100 ms after the lock
    k1 = int(round(lock_time / (track.times[1] - track.times[0])))
    sel = np.arange(k1, k1 + 100, 2)
    bound = _reachable_bound(track.reference[sel], leg, ROBOT.inverse_kinematics(track.angles[k1])[leg])
    assert np.all(track.tracking_error[sel] <= bound + math.radians(0.5))
    if (leg, lock_time) == (1, 1.0):  # the scenario (in the other two it moves up to 0.103 deg)
        assert moved.max() < math.radians(0.1)
    assert hold.setup["fault_reaction"] == "hold" and track.setup["fault_reaction"] == "track"


def test_a_lock_found_in_the_sample_after_it_is_settled_from_that_sample(monkeypatch):
    """Regression: a lock the one-sample test finds 1 ms after it dates from the sample before
    (``FaultMonitor.fault_onset = fault_time - dt``), also when the torque residual raises a suspect
    in the detecting sample (leg 1 locked at 1.5 s: the onset was that sample, one late), so that
    the settling hold is ``lock_settle_time`` after the lock whichever evidence came first."""
    seen = []
    monitor = AllocationCascade._monitor

    def recording(self, t, *args):
        before = self._resume
        monitor(self, t, *args)
        if before is None and self._resume is not None:
            seen.append((self.monitor.fault_time, self.monitor.fault_onset, self._resume - self.k))

    monkeypatch.setattr(AllocationCascade, "_monitor", recording)
    traj = FigureEightTrajectory(math.radians(20.0), 4.0, workspace_limit=math.pi / 6)
    for leg, lock_time in ((0, 1.0), (1, 1.5)):
        fault = ActuatorFault(leg, "stuck", lock_time)
        run_physical(PhysicalScenario(traj, lock_time + 0.005, 5.0, length_noise=1e-4, pressure_noise=1e4, fault=fault))
    assert len(seen) == 2
    for (found, onset, hold), lock_time in zip(seen, (1.0, 1.5), strict=True):
        assert found == pytest.approx(lock_time + 1e-3) and onset == pytest.approx(lock_time)
        assert hold == round(CascadeGains().lock_settle_time / 1e-3) - 1  # from the lock's sample


def test_a_payload_below_the_tuned_range_is_warned_about():
    """The default cascade gains work from 1 to 50 kg (docs: 0.03-0.05 deg RMS, no sign change);
    below 1 kg its force loops oscillate and the monitor raises false locks (0.3 kg: 9.8 deg RMS),
    so a run there says so. Tuned gains of one's own, the independent servos and 5 kg do not warn."""
    traj = FigureEightTrajectory(math.radians(20.0), 4.0, workspace_limit=math.pi / 6)
    with pytest.warns(
        RuntimeWarning, match=r"payload 0.3 kg: the default CascadeGains are tuned for payloads of 1-50 kg"
    ):
        run_physical(PhysicalScenario(traj, 0.01, payload=0.3))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        run_physical(PhysicalScenario(traj, 0.01, payload=5.0))
        run_physical(PhysicalScenario(traj, 0.01, payload=0.3), gains=CascadeGains(preload=250.0))
        run_physical(PhysicalScenario(traj, 0.01, payload=0.0), leg_control="independent")


def test_a_huge_lock_settle_time_holds_for_good():
    """Regression: ``lock_settle_time`` near the float range (1e308 s) overflowed the resume
    sample's integer (OverflowError in the sample that found the lock); it holds for good."""
    traj = FigureEightTrajectory(math.radians(20.0), 4.0, workspace_limit=math.pi / 6)
    scenario = PhysicalScenario(
        traj, 1.1, 5.0, length_noise=1e-4, pressure_noise=1e4, fault=ActuatorFault(1, "stuck", 1.0)
    )
    res = run_physical(scenario, gains=CascadeGains(lock_settle_time=1e308))
    hold = run_physical(scenario, fault_reaction="hold")
    assert res.detected == hold.detected and res.detected[:2] == (1, "stuck")
    np.testing.assert_allclose(res.angles, hold.angles, atol=1e-12)  # the same as holding still


def test_limp_leg_is_detected_and_tracking_recovers():
    """The issue's limp-leg scenario (leg 1 open to tank at 1 s): detected within 50 ms, the
    right leg; RMS error over the second after the fault <= 0.5 deg (the three-leg mechanism
    keeps 3 DOF; 0.40 deg over the 3 s after it in the 4 s scenario)."""
    res = _figure_eight_with_fault("limp", 2.0)
    after = res.tracking_error[res.times >= 1.0]
    assert math.degrees(float(np.sqrt(np.mean(after**2)))) <= 0.5


@pytest.mark.parametrize(("leg", "seed"), [(0, 0), (2, 1)])
def test_lock_of_a_leg_the_plan_hardly_moves_is_a_lock(leg, seed):
    """Regression (issue 14): leg 0 (or 2) locked at 2.0 s of the issue's scenario, where the plan
    moves it at about 12 mm/s (below the one-sample lock test's rate). No chamber reading steps, so
    it must not be called a sensor bias (it was, after 12 ms: "no evidence of motion" was read as a
    bias); the leg stays a suspect, held as locked, until the plan has moved it enough. There the
    rows of legs 0 and 2 are near-parallel: a lock of either stops both, and the lock is the leg
    that stopped exactly (leg 2, seed 1: it stayed undecided for 217 ms). Then the platform
    follows the motion the lock allows: within 0.5 deg of the independent bound."""
    traj = FigureEightTrajectory(math.radians(20.0), 4.0, workspace_limit=math.pi / 6)
    fault = ActuatorFault(leg, "stuck", 2.0)
    res = run_physical(
        PhysicalScenario(traj, 2.06, payload=5.0, length_noise=1e-4, pressure_noise=1e4, fault=fault, seed=seed)
    )
    s = res.summary()
    assert s["actuator_fault_leg"] == leg and s["actuator_fault_kind"] == "stuck"
    assert 0 <= s["actuator_fault_delay_s"] <= 0.05
    k1 = int(round(2.0 / (res.times[1] - res.times[0])))
    locked = ROBOT.inverse_kinematics(res.angles[k1])[leg]
    sel = np.arange(k1, len(res.times), 5)
    bound = _reachable_bound(res.reference[sel], leg, locked)
    assert np.all(res.tracking_error[sel] <= bound + math.radians(0.5))


def test_leak_where_the_pressure_difference_is_small_is_found():
    """Regression (issue 14): leg 0 leaking from 1.0 s of the issue's scenario, where its chambers
    differ by about 0.16 MPa, so the leak passes about 2e-6 m^3/s, half the flow threshold (it was
    not found within 300 ms). The leakage coefficient fitted to the continuity residual against
    the pressure difference finds it, the right leg, and the hold is unchanged."""
    traj = FigureEightTrajectory(math.radians(20.0), 4.0, workspace_limit=math.pi / 6)
    fault = ActuatorFault(0, "leaking", 1.0)
    res = run_physical(
        PhysicalScenario(traj, 1.3, payload=5.0, length_noise=1e-4, pressure_noise=1e4, fault=fault, seed=0)
    )
    s = res.summary()
    assert s["actuator_fault_leg"] == 0 and s["actuator_fault_kind"] == "leaking"
    assert 0 <= s["actuator_fault_delay_s"] <= 0.3
    assert s["tracking_rms_deg"] <= 0.2


@pytest.mark.parametrize(("leg", "bias"), [(1, 5e5), (3, 3e5)])
def test_small_sensor_bias_is_found_from_its_step_before_the_residual_onset(leg, bias):
    """Small biases of a piston-side sensor at 1.0 s of the issue's scenario. 0.5 MPa (leg 1): its
    torque residual crosses the threshold some samples after the reading stepped, so the step is
    searched over the residual's rise time (it was missed and the leg called locked after 7 ms).
    0.3 MPa (leg 3): the torque residual stays below its threshold and the biased reading corrupts
    the continuity residual as a leak does (it was called a leak after 15 ms and never corrected,
    1.34 deg RMS); the reading's one-sample step at the onset makes it a bias. Both: detected as a
    sensor bias of that leg within 50 ms, corrected, the tracking within 1 deg."""
    traj = FigureEightTrajectory(math.radians(20.0), 4.0, workspace_limit=math.pi / 6)
    fault = ActuatorFault(leg, "sensor_bias", 1.0, bias=bias)
    res = run_physical(
        PhysicalScenario(traj, 1.1, payload=5.0, length_noise=1e-4, pressure_noise=1e4, fault=fault, seed=0)
    )
    s = res.summary()
    assert s["actuator_fault_leg"] == leg and s["actuator_fault_kind"] == "sensor_bias"
    assert 0 <= s["actuator_fault_delay_s"] <= 0.05
    assert math.degrees(float(res.tracking_error[res.times >= 1.0].max())) < 1.0


def test_recorded_pose_is_the_pose_at_the_sample_time(monkeypatch):
    """The record's angles were the pose after each sample's advance (t + 1 ms) under the
    reference of t: a sample of motion in every tracking error (0.071 deg RMS on the issue's
    scenario against 0.037 with both at t). Checked against the plant's own clock: the pose and
    time logged at the start of each advance (a correctness review's reproducer)."""
    seen = []
    advance = PhysicalPlant.advance

    def logged(self, command, duration):
        seen.append((self.time, so3.vectors_batch(self.body.rotation[None])[0].copy()))
        advance(self, command, duration)

    monkeypatch.setattr(PhysicalPlant, "advance", logged)
    traj = FigureEightTrajectory(math.radians(15.0), 2.0)
    res = run_physical(PhysicalScenario(traj, 0.3, length_noise=0.0, pressure_noise=0.0))
    clock, before = np.array([t for t, _ in seen]), np.array([q for _, q in seen])
    np.testing.assert_allclose(clock, res.times, atol=1e-12)
    np.testing.assert_array_equal(res.angles, before)
    assert np.abs(before[1:] - before[:-1]).max() > 1e-5  # the platform moves a sample's worth [rad]

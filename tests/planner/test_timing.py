"""Motion timing within the speed preset: toppra along the planned path, from the arm's own velocity,
and every trajectory the planner publishes and robot_sim runs within the preset's velocity and
acceleration limits, over random queries and preemptions (hypothesis)."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings as hsettings, strategies as st

from services.planner.stomp import StompConfig, quintic_seed, seed_duration
from services.planner.timing import Timing
from services.robot_sim.executor import LIMIT_TOLERANCE, Executor, TrajectoryRejected, joint_move, validate
from shared.contract.messages import Trajectory
from shared.workcell import arm
from shared.workcell.trajectory import JointCurve, limit_violation
from tests.planner.test_policy import detection, heatmap, make_manager, trajectories

EXPRESS = arm.preset("express")
TIMING = Timing(EXPRESS)


def _ratios(curve: JointCurve, limits=EXPRESS) -> tuple[float, float]:
    vel, acc = curve.peaks()
    return float(np.max(vel / limits.velocity)), float(np.max(acc / limits.acceleration))


def test_a_path_from_rest_is_timed_to_rest_and_saturates_a_limit_without_breaking_one():
    q0, qg = arm.READY_Q, arm.READY_Q + np.array([0.6, -0.4, 0.3, 0.5, -0.2, 0.4, 0.8])
    timed = TIMING.parameterise(quintic_seed(q0, qg, 32, 1.5), None, 1.5)
    curve = JointCurve(timed.times, timed.q, timed.dq)
    np.testing.assert_allclose(curve.eval(0.0)[0], q0)
    np.testing.assert_allclose(curve.eval(timed.duration)[0], qg)
    np.testing.assert_allclose(timed.dq[[0, -1]], 0.0, atol=1e-12)
    v_ratio, a_ratio = _ratios(curve)
    assert v_ratio <= 1.0 and a_ratio <= 1.0
    # time-optimal: some joint runs at (nearly) its planned share of a limit somewhere
    assert max(v_ratio, a_ratio) > 0.85
    # and it is faster than the uniform timing at the URDF speed limits it replaces
    assert timed.duration < 1.875 * np.max(np.abs(qg - q0) / arm.MAX_VELOCITY)


def test_a_path_whose_waypoints_pause_and_bunch_is_still_timed_from_rest_within_the_preset():
    """A re-plan's path may repeat waypoints (a joint that waits) or bunch them: the spline through
    them swings, and toppra along it crawls past any sensible duration. The same path, resampled
    evenly along its length, is timed instead (these random walks failed 1 in 60 before)."""
    rng = np.random.default_rng(0)
    for _ in range(300):
        n = int(rng.integers(8, 40))
        steps = rng.normal(0.0, 0.05, (n, 7))
        steps[rng.random(n) < 0.3] = 0.0  # some waypoints repeat the one before
        path = arm.READY_Q + np.cumsum(steps, axis=0)
        timed = TIMING.parameterise(path)
        curve = JointCurve(timed.times, timed.q, timed.dq)
        np.testing.assert_allclose(curve.eval(0.0)[0], path[0])
        np.testing.assert_allclose(curve.eval(timed.duration)[0], path[-1])
        assert limit_violation(curve, EXPRESS.velocity, EXPRESS.acceleration, LIMIT_TOLERANCE) is None


def test_from_rest_the_timing_depends_on_the_path_not_on_how_its_waypoints_are_spread():
    """STOMP's paths are its uniformly timed waypoints, bunched where a quintic starts and stops: from
    rest they are timed as the same path with its waypoints evenly spread (before, 8 % slower)."""
    rng = np.random.default_rng(3)
    for _ in range(20):
        q0 = np.clip(arm.READY_Q + rng.uniform(-0.4, 0.4, 7), arm.LOWER, arm.UPPER)
        qg = np.clip(q0 + rng.uniform(-0.7, 0.7, 7), arm.LOWER, arm.UPPER)
        nominal = seed_duration(q0, qg, None, StompConfig(), 32)
        bunched = TIMING.parameterise(quintic_seed(q0, qg, 32, nominal), None, nominal)
        even = TIMING.parameterise(np.linspace(q0, qg, 32))
        assert bunched.duration == pytest.approx(even.duration, rel=0.01)
        curve = JointCurve(bunched.times, bunched.q, bunched.dq)
        assert limit_violation(curve, EXPRESS.velocity, EXPRESS.acceleration) is None


def test_slower_presets_give_slower_motions():
    path = quintic_seed(arm.READY_Q, arm.READY_Q + 0.5, 32, 1.0)
    durations = [Timing(arm.preset(name)).parameterise(path, None, 1.0).duration
                 for name in ("slow", "medium", "fast", "express")]
    assert durations == sorted(durations, reverse=True) and durations[0] > 2 * durations[-1]


@hsettings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), frac=st.floats(0.05, 0.95))
def test_a_motion_taking_over_a_running_one_starts_at_its_velocity_within_the_limits(seed, frac):
    rng = np.random.default_rng(seed)
    q0 = arm.READY_Q + rng.uniform(-0.4, 0.4, 7)
    first = TIMING.parameterise(quintic_seed(q0, q0 + rng.uniform(-1, 1, 7), 32, 1.5), None, 1.5)
    running = JointCurve(first.times, first.q, first.dq)
    t_switch = frac * first.duration
    q1, v1 = running.eval(t_switch)
    path = quintic_seed(q1, q1 + rng.uniform(-1, 1, 7), 32, 1.5, v1)
    second = TIMING.parameterise(path, v1, 1.5)
    assert not second.fallback
    curve = JointCurve(second.times, second.q, second.dq)
    q2, v2 = curve.eval(0.0)
    np.testing.assert_allclose(q2, q1, atol=1e-9)
    np.testing.assert_allclose(v2, v1, atol=1e-9)  # continuous velocity at the switch
    a_before = running.accel_many(np.array([t_switch]))[0]
    a_after = curve.accel_many(np.array([0.0]))[0]
    tol = 1 + LIMIT_TOLERANCE
    assert np.all(np.abs(a_before) <= EXPRESS.acceleration * tol)
    assert np.all(np.abs(a_after) <= EXPRESS.acceleration * tol)  # bounded acceleration at the switch
    assert limit_violation(curve, EXPRESS.velocity, EXPRESS.acceleration, LIMIT_TOLERANCE) is None


def _run_in_executor(outs_by_time, limits=EXPRESS):
    """Submit each published trajectory to an executor at the time it takes effect; the executor's
    reference every 2 ms from the first to past the last; the rejections."""
    ex = Executor(arm.READY_Q, watchdog_s=10.0, limits=limits)
    rejected = []
    pending = sorted(outs_by_time, key=lambda o: o.available_t)
    t_first = pending[0].available_t
    t_end = max(o.trajectory.times[-1] for o in pending) + 0.5
    ts = np.arange(t_first, t_end, 0.002)
    qs, vs, accs = [], [], []
    k = 0
    for t in ts:
        while k < len(pending) and pending[k].available_t <= t:
            try:
                ex.submit(pending[k].trajectory, t)
            except ValueError as exc:
                rejected.append(str(exc))
            k += 1
        ex.keepalive(t)
        q, v = ex.reference(t)
        qs.append(q), vs.append(v), accs.append(ex.reference_accel_many(np.array([t]))[0])
    return np.array(qs), np.array(vs), np.array(accs), rejected


@hsettings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(cells=st.lists(st.tuples(st.integers(0, 4), st.integers(0, 9)), min_size=1, max_size=3),
       gaps=st.lists(st.floats(0.15, 0.8), min_size=3, max_size=3),
       target=st.tuples(st.integers(0, 4), st.integers(0, 9)),
       mode=st.sampled_from(["preemptive", "reactive"]))
def test_every_published_trajectory_and_every_executed_motion_keeps_the_preset(goals, cells, gaps, target, mode):
    m, s = make_manager(goals, mode=mode, dwell_s=0.1, persist=1)
    outs, t = [], 1.0
    for cell, gap in zip(cells, gaps):  # predictions that preempt each other mid-motion
        outs += m.on_heatmap(heatmap(t, cell, 0.7))
        t += gap
    outs += m.on_detection(detection(s, t, target))  # the definitive action takes over
    published = [o for o in outs if o.trajectory is not None]
    assert published, "the definitive action publishes a trajectory"
    for o in published:
        why = limit_violation(JointCurve.of(o.trajectory), EXPRESS.velocity, EXPRESS.acceleration, LIMIT_TOLERANCE)
        assert why is None, f"{o.trajectory.kind} {o.trajectory.stage}: {why}"
    q, v, a, rejected = _run_in_executor(published)
    assert rejected == []
    tol = 1 + LIMIT_TOLERANCE
    assert np.all(np.abs(v) <= EXPRESS.velocity * tol), "speed above the preset"
    assert np.all(np.abs(a) <= EXPRESS.acceleration * tol), "acceleration above the preset"
    # continuous velocity across every switch: no step larger than the acceleration limit allows
    assert np.all(np.abs(np.diff(v, axis=0)) <= EXPRESS.acceleration * tol * 0.002 + 1e-9)


@pytest.mark.parametrize("name", ["slow", "express"])
def test_the_executor_rejects_a_trajectory_breaking_the_preset_acceleration(name):
    limits = arm.preset(name)
    slow, express = arm.preset("slow"), arm.preset("express")
    # a short move at the slow preset's speeds but the express preset's accelerations
    fast_start = arm.Limits("mixed", slow.velocity, express.acceleration)
    traj = joint_move(arm.READY_Q, arm.READY_Q + 0.05, 0.0, speed=1.0, limits=fast_start)
    if name == "express":
        validate(traj, 0.0, arm.READY_Q, limits)  # within its own preset
    else:
        with pytest.raises(TrajectoryRejected, match=r"acceleration .* exceeds its limit .*\(slow preset\)"):
            validate(traj, 0.0, arm.READY_Q, limits)


def test_blended_stages_pass_their_goals_without_stopping_and_arrive_sooner(goals):
    durations = {}
    for blend in (False, True):
        m, s = make_manager(goals, mode="reactive", blend_stages=blend)
        (defi,) = trajectories(m.on_detection(detection(s, 1.0, (2, 4))))
        assert defi.stage == "pregrasp+grasp+close+lift"
        curve = JointCurve.of(defi)
        assert limit_violation(curve, EXPRESS.velocity, EXPRESS.acceleration, LIMIT_TOLERANCE) is None
        pregrasp_end, grasp_end = defi.stage_times[1:3]
        speed_at = lambda t: float(np.abs(curve.eval(t)[1]).max())  # noqa: E731
        if blend:
            assert speed_at(pregrasp_end) > 0.05  # passed, not stopped at
        else:
            assert speed_at(pregrasp_end) < 1e-9
        assert speed_at(grasp_end) < 1e-9  # the grasp pose is reached at rest either way
        # every stage goal is on the curve
        for t_end, k in zip((pregrasp_end, grasp_end), range(2)):
            np.testing.assert_allclose(curve.eval(t_end)[0], m.state.active.stages[k].goal, atol=1e-6)
        durations[blend] = grasp_end - defi.times[0]
    assert durations[True] < durations[False] - 0.05


def test_timing_returns_the_trajectories_it_was_recorded_with():
    """A change made for speed returns the same trajectories (times, positions, velocities within
    1e-9) as the code tests/planner/data/record_timing.py recorded them from."""
    from tests.planner.data.record_timing import OUT, run

    rec = np.load(OUT)
    n = len([k for k in rec.files if k.endswith("_kind")])
    assert n > 30
    for k in range(n):
        kind = str(rec[f"{k}_kind"])
        paths = [rec[f"{k}_path{i}"] for i in range(3) if f"{k}_path{i}" in rec.files]
        v0 = rec[f"{k}_v0"] if len(rec[f"{k}_v0"]) else None
        nominal = None if np.isnan(rec[f"{k}_nominal"]) else float(rec[f"{k}_nominal"])
        got = run(TIMING, kind, paths, v0, nominal)
        assert len(got) == len([f for f in rec.files if f.startswith(f"{k}_out") and f.endswith("_times")])
        for i, tm in enumerate(got):
            assert tm.fallback == bool(rec[f"{k}_out{i}_fallback"]), f"case {k} ({kind})"
            for name in ("times", "q", "dq"):
                np.testing.assert_allclose(getattr(tm, name), rec[f"{k}_out{i}_{name}"], rtol=0, atol=1e-9,
                                           err_msg=f"case {k} ({kind}) stage {i} {name}")


def test_a_ruckig_takeover_starts_at_the_arm_state_and_keeps_the_preset_where_toppra_finds_none():
    """`Timing.takeover`: from a running motion's state straight to a nearby goal at rest, within
    the preset, every time - also for the takeovers toppra cannot time along the seed path from the
    arm's velocity (the bench's moving starts fall back about a quarter of the time)."""
    rng = np.random.default_rng(3)
    toppra_fallbacks = 0
    for _ in range(30):
        q0 = arm.READY_Q + rng.uniform(-0.4, 0.4, 7)
        first = TIMING.parameterise(quintic_seed(q0, q0 + rng.uniform(-1, 1, 7), 32, 1.5), None, 1.5)
        running = JointCurve(first.times, first.q, first.dq)
        t_switch = rng.uniform(0.2, 0.8) * first.duration
        (q1,), (v1,) = running.eval_many(np.array([t_switch]))
        a1 = running.accel_many(np.array([t_switch]))[0]
        goal = np.clip(first.q[-1] + rng.uniform(-0.3, 0.3, 7), arm.LOWER, arm.UPPER)
        nominal = seed_duration(q1, goal, v1, StompConfig(), 32)  # STOMP's seed from here (as the bench)
        toppra_fallbacks += TIMING.parameterise(quintic_seed(q1, goal, 32, nominal, v1), v1, nominal).fallback
        timed = TIMING.takeover(q1, v1, goal, a1)
        assert timed is not None
        np.testing.assert_allclose(timed.q[0], q1, atol=1e-12)
        np.testing.assert_allclose(timed.dq[0], v1, atol=1e-12)  # continuous velocity at the switch
        np.testing.assert_allclose(timed.q[-1], goal, atol=1e-9)
        np.testing.assert_allclose(timed.dq[-1], 0.0, atol=1e-12)
        curve = JointCurve(timed.times, timed.q, timed.dq)
        # and continuous acceleration (toppra's start has an acceleration of its own)
        np.testing.assert_allclose(curve.accel_many(np.array([0.0]))[0], a1, atol=1e-6)
        assert limit_violation(curve, EXPRESS.velocity, EXPRESS.acceleration, LIMIT_TOLERANCE) is None
        traj = Trajectory(t=0.0, id="b", kind="definitive", times=t_switch + timed.times, q=timed.q,
                          gripper=np.ones(len(timed.q)), dq=timed.dq)
        validate(traj, t_switch, q1, EXPRESS)  # robot_sim accepts it as it is
    assert toppra_fallbacks >= 3, "some of these takeovers are ones toppra cannot time from the velocity"

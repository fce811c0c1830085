"""The planner and robot_sim as services over real Zenoh (loopback router), as `handover up` runs
them: the simulator is reset (as the control service does at a trial start) while a predictive
motion runs, and the planner's next plans are executed, not rejected. The test stands in for
intent with a heatmap naming a cell, stamped with the newest robot state's sim time."""
from __future__ import annotations

import subprocess
import sys
import time

import numpy as np
import pytest

from shared.workcell import arm
from shared.runtime.bus import Bus
from shared.contract.messages import Heatmap, PlannerStatus, ResetRequest, RobotState, Trajectory, TrialEvent
from tests.conftest import ROOT, service_env, stop_process, wait_reply


def _heatmap(t, cell, p_hat=0.8):
    p = np.zeros((5, 10), np.float32)
    p[tuple(cell)] = p_hat
    return Heatmap(t=t, p=p, p_bar=p, p_hat=p_hat, cell=list(cell))


def _wait_ready(bus: Bus, names, timeout=60.0) -> None:
    for name in names:
        wait_reply(bus, bus.keys.status(name), timeout,
                   until=lambda r, name=name: r.ok and (name != "planner" or r.data.get("ready")))


def _drive(bus, state, trajs, cell, until, timeout=20.0):
    """Publish heatmaps for ``cell`` at ~20 Hz until ``until(latest robot state, trajectories)``."""
    got: list[Trajectory] = []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        st = state.get()
        if st is not None:
            bus.publish(bus.keys.heatmap, _heatmap(st.t, cell))
        while not trajs.empty():
            got.append(trajs.get())
        if st is not None and until(st, got):
            return st, got
        time.sleep(0.05)
    raise AssertionError(f"timed out; trajectories {[t.id for t in got]}, state {st and st.trajectory_id}")


@pytest.mark.slow
def test_a_sim_reset_during_a_predictive_motion_is_followed_by_executed_plans(settings, router_endpoint):
    env = service_env(router_endpoint, HANDOVER_SIM__CAMERAS="false")
    procs = [subprocess.Popen([sys.executable, "-m", f"services.{name}"], cwd=ROOT, env=env,
                              stderr=subprocess.DEVNULL) for name in ("robot_sim", "planner")]
    try:
        with Bus(settings, "test") as bus:
            events = bus.subscribe_queue(bus.keys.trial_events, TrialEvent)
            trajs = bus.subscribe_queue(bus.keys.trajectory, Trajectory)
            statuses = bus.subscribe_queue(bus.keys.planner_status, PlannerStatus)
            state = bus.subscribe_latest(bus.keys.robot_state, RobotState)
            _wait_ready(bus, ("robot_sim", "planner"))
            time.sleep(0.3)
            # a predictive motion towards the far right corner, running in the simulator
            st, first = _drive(bus, state, trajs, (0, 9), lambda st, got: any(
                t.kind == "predictive" and st.trajectory_id == t.id and st.t > 0.5 * (t.times[0] + t.times[-1])
                for t in got))
            assert np.abs(st.q - arm.READY_Q).max() > 0.1  # really under way
            assert bus.request(bus.keys.sim_reset, ResetRequest(t=st.t, seed=0), timeout=5.0).ok
            t_reset = st.t
            # a new guess after the reset: the planner must plan it from the ready pose it was reset to
            st, after = _drive(bus, state, trajs, (4, 2), lambda st, got: any(
                t.goal_cell == [4, 2] and st.trajectory_id == t.id for t in got))
            new = next(t for t in after if t.goal_cell == [4, 2])
            np.testing.assert_allclose(new.q[0], arm.READY_Q, atol=0.02)
            time.sleep(0.3)
            ours = [t.id for t in first + after]
            evs = []
            while not events.empty():
                evs.append(events.get())
            rejected = [e.data for e in evs if e.event == "trajectory_rejected" and e.data.get("id") in ours]
            assert rejected == []
            assert any(e.event == "sim_reset" and e.t >= t_reset - 0.05 for e in evs)
            notes = []
            while not statuses.empty():
                notes.append(statuses.get().note)
            assert any(n.startswith("sim reset") for n in notes), notes
    finally:
        for proc in procs:
            stop_process(proc)

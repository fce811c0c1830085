"""The lockstep clock: sim time advances exactly as asked and every stream comes at its rate."""
from __future__ import annotations

import pytest

from shared.runtime.config import Settings


def test_steps_of_a_thirtieth_of_a_second_stay_on_a_30hz_clock(sim):
    states = skeletons = objects = 0
    for _ in range(90):
        out = sim.step(1 / 30)
        states += len(out.robot_states)
        skeletons += len(out.skeletons)
        objects += len(out.objects)
        assert out.clock.t == out.t == sim.t
    assert sim.t == pytest.approx(3.0, abs=sim.dt / 2)
    assert states == pytest.approx(300, abs=1)
    assert skeletons == pytest.approx(90, abs=1) and objects == skeletons


def test_every_output_is_stamped_with_the_sim_time_it_describes(sim):
    out = sim.step(0.1)
    ts = [m.t for m in out.robot_states]
    assert ts == sorted(ts) and ts[-1] == pytest.approx(sim.t)
    assert all(abs(a - b - 0.01) < 1e-9 for a, b in zip(ts[1:], ts[:-1]))
    for m in (*out.robot_states, *out.skeletons, *out.objects):
        m.encode()


def test_reset_can_keep_the_clock_running(sim):
    sim.step(0.5)
    sim.start_placement((1, 1))
    sim.step(0.2)
    sim.reset(keep_time=True)
    assert sim.t == pytest.approx(0.7)
    assert sim.plan is None and sim.objects().ids == []
    out = sim.step(0.05)
    assert all(s.t > 0.7 for s in out.robot_states)
    sim.reset()
    assert sim.t == 0.0


def test_robot_state_rate_follows_the_config():
    from services.robot_sim.sim import Simulator

    s = Simulator(Settings(rates={"robot_state_hz": 250.0, "skeleton_hz": 15.0}), cameras=False)
    try:
        out = s.step(1.0)
        assert len(out.robot_states) == pytest.approx(250, abs=1)
        assert len(out.skeletons) == pytest.approx(15, abs=1)
    finally:
        s.close()

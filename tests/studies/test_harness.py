"""The lockstep harness charges each stage's compute to sim time and keeps the services' order."""
import numpy as np
import pytest

from services.perception.pipeline import PerceptionCore
from shared.contract.messages import Heatmap
from shared.runtime.config import Settings
from studies.lockstep import Lockstep, Worker
from studies.person import PersonSource


def test_a_wall_charged_worker_queues_its_inputs_and_a_fixed_one_only_delays_them():
    wall = Worker("wall")
    assert wall.done(1.0, 0.05) == pytest.approx(1.05)
    assert wall.done(1.02, 0.05) == pytest.approx(1.10)  # arrived while busy: waits for the worker
    assert wall.done(2.0, 0.01) == pytest.approx(2.01)
    fixed = Worker(0.2)
    assert fixed.done(1.0, 5.0) == pytest.approx(1.2) and fixed.done(1.05, 5.0) == pytest.approx(1.25)
    with pytest.raises(ValueError):
        Worker(-0.1)


def test_heatmaps_arrive_a_fixed_intent_latency_after_their_frame_and_in_order():
    settings = Settings()
    perception = PerceptionCore(settings)
    perception.reset(seed=1)
    n, m = settings.grid.shape

    def oracle(feat):
        return Heatmap(t=feat.t, p=np.zeros((n, m), np.float32), p_bar=np.zeros((n, m), np.float32), p_hat=0.0,
                       cell=[0, 0])

    person = PersonSource(settings, participant_seed=3, placement_id=1)
    harness = Lockstep(settings, person, features=perception.on_skeleton, detection=None, intent=oracle,
                       planner=None, intent_latency=0.1)
    arrivals, features = [], []
    for rec in harness.run_until(2.0, dt=0.05):
        arrivals += [(h.t, rec.t) for h in rec.heatmaps]
        features += rec.features
        assert all(f.t <= rec.t + 1e-9 for f in rec.features)  # perception: available at the frame's t
    assert len(features) >= 0.9 * 2.0 * settings.rates.skeleton_hz  # a few frames lost in sensing at most
    assert [t for t, _ in arrivals] == [f.t for f in features][:len(arrivals)]  # one per frame, in order
    assert all(t + 0.1 <= seen + 1e-9 < t + 0.1 + 0.05 for t, seen in arrivals)  # delayed, exact to one step
    assert len(features) - len(arrivals) <= 4  # the last 0.1 s are still in flight

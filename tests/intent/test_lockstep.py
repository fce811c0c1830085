"""In lockstep with the simulator and perception, the shipped model reads placements it never saw."""
import torch

from services.robot_sim.sim import Simulator
from shared.runtime.config import Settings
from studies.lockstep import Lockstep

torch.set_num_threads(1)


def test_simulator_to_perception_to_intent_predicts_the_placed_cell_before_release():
    settings = Settings()
    # intent's measured inference time delays each heatmap (the harness's default charge)
    harness = Lockstep(settings, Simulator(settings, cameras=False), detection=None, planner=None)
    skeletons, features, heatmaps, hits = [], [], [], []

    def run(t_end, dt):
        for rec in harness.run_until(t_end, dt):
            skeletons.extend(sk.t for sk in rec.sim.skeletons)
            features.extend(rec.features)
            heatmaps.extend(rec.heatmaps)

    try:
        harness.reset(seed=0, keep_time=False)
        for k, cell in enumerate([(1, 2), (3, 8), (4, 5)]):
            plan = harness.sim.start_placement(cell, participant_seed=424242, seed=k)
            run(plan.t_release, 0.02)
            last = heatmaps[-1]
            assert last.t < plan.t_release
            hits.append(abs(last.cell[0] - cell[0]) <= 1 and abs(last.cell[1] - cell[1]) <= 2)
            run(plan.t_done + 0.2, 0.05)  # the service keeps answering while the hand withdraws
    finally:
        harness.close()
    intent = harness.predictor
    # every feature frame (each answering a skeleton) got its heatmap, stamped with the frame's t;
    # only the last one may still be in flight (delayed by its inference time)
    assert intent.skipped == 0 and "no_heatmaps" not in harness.counters
    assert set(f.t for f in features) <= set(skeletons)
    assert len(features) - 1 <= len(heatmaps) <= len(features)
    assert [h.t for h in heatmaps] == [f.t for f in features[:len(heatmaps)]]
    # nothing tells intent where a placement begins: it resets at the start and when the person rests
    assert intent.resets - intent.rest_resets == 1 and intent.rest_resets >= 3
    assert [h.episode for h in heatmaps] == sorted(h.episode for h in heatmaps)
    assert sum(hits) >= 2, hits

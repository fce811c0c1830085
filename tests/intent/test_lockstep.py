"""In lockstep with the simulator and perception, the shipped model reads placements it never saw."""
import pytest
import torch

from services.intent.predictor import IntentPredictor
from services.perception.pipeline import PerceptionCore
from shared.runtime.config import Settings

torch.set_num_threads(1)


def test_simulator_to_perception_to_intent_predicts_the_placed_cell_before_release():
    sim_mod = pytest.importorskip("services.robot_sim.sim")
    settings = Settings()
    sim = sim_mod.Simulator(settings, cameras=False)
    perception, intent = PerceptionCore(settings), IntentPredictor(settings)
    hits = []
    try:
        sim.reset(seed=0)
        for k, cell in enumerate([(1, 2), (3, 8), (4, 5)]):
            plan = sim.start_placement(cell, participant_seed=424242, seed=k)
            last = None
            while sim.t < plan.t_release:
                for sk in sim.step(0.02).skeletons:
                    feat = perception.on_skeleton(sk)
                    if feat is not None:
                        hm = intent.step(feat)
                        assert hm is not None and hm.t == sk.t and hm.placement_id == feat.placement_id
                        last = hm
            hits.append(abs(last.cell[0] - cell[0]) <= 1 and abs(last.cell[1] - cell[1]) <= 2)
            while sim.t < plan.t_done + 0.2:  # the service keeps answering while the hand withdraws
                for sk in sim.step(0.05).skeletons:
                    feat = perception.on_skeleton(sk)
                    if feat is not None:
                        assert intent.step(feat) is not None
    finally:
        sim.close()
    assert intent.resets - intent.rest_resets == 3  # one per placement (the stream has no gaps), plus rests
    assert sum(hits) >= 2, hits

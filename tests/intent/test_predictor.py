"""The intent core answers every feature frame with a heatmap and resets between placements."""
import numpy as np
import pytest
import torch

from services.intent.predictor import IntentPredictor
from services.perception.pipeline import PerceptionCore
from shared.contract.messages import Features, Heatmap
from shared.runtime.config import Settings
from studies.intent.evaluate import predict_maps, weighted_maps
from studies.lockstep import Lockstep
from studies.person import PersonSource

torch.set_num_threads(1)


def frames(ds, p, placement_id, t_offset=0.0):
    sl = ds.frames(p)
    return [Features(t=float(t) + t_offset, f=f, valid=v, layout=1, placement_id=placement_id)
            for t, f, v in zip(ds.t[sl], ds.f[sl], ds.valid[sl])]


def test_one_heatmap_per_frame_stamped_with_the_input_t_equal_to_batch_inference(small_checkpoint):
    ckpt, _, ds = small_checkpoint
    pred = IntentPredictor(Settings(), ckpt)
    out = [pred.step(msg) for msg in frames(ds, 0, placement_id=1)]
    assert all(isinstance(h, Heatmap) for h in out)
    assert [h.t for h in out] == [float(t) for t in ds.t[ds.frames(0)]]
    whole = predict_maps(ckpt.build(), ckpt.normalizer, ds.subset([0]))[0]
    np.testing.assert_allclose(np.stack([h.p for h in out]), whole, atol=1e-5)
    s = Settings().intent
    bar = weighted_maps(whole, s.history, s.decay)
    np.testing.assert_allclose(np.stack([h.p_bar for h in out]), bar, atol=1e-5)
    last = out[-1]
    assert last.p_hat == pytest.approx(float(last.p_bar.max()), rel=1e-6)
    assert tuple(last.cell) == np.unravel_index(np.argmax(last.p_bar), last.p_bar.shape)
    Heatmap.decode(last.encode())  # valid on the wire


def test_a_new_placement_resets_the_hidden_state_and_the_history(small_checkpoint):
    ckpt, _, ds = small_checkpoint
    pred = IntentPredictor(Settings(), ckpt)
    for msg in frames(ds, 0, placement_id=1):
        pred.step(msg)
    second = [pred.step(m) for m in frames(ds, 1, placement_id=2, t_offset=ds.t[ds.frames(0)][-1] + 0.033)]
    fresh = IntentPredictor(Settings(), ckpt)
    alone = [fresh.step(m) for m in frames(ds, 1, placement_id=2)]
    np.testing.assert_allclose(np.stack([h.p_bar for h in second]), np.stack([h.p_bar for h in alone]), atol=1e-6)
    assert pred.resets == 2


def test_a_gap_in_the_features_resets_the_state_but_steady_frames_do_not(small_checkpoint):
    ckpt, _, ds = small_checkpoint
    settings = Settings(intent={"gap_reset_s": 0.5})
    msgs = frames(ds, 2, placement_id=5)
    pred = IntentPredictor(settings, ckpt)
    for m in msgs[:10]:
        pred.step(m)
    assert pred.resets == 1 and pred.frames == 10
    late = msgs[10]
    late.t = msgs[9].t + 0.6
    pred.step(late)
    assert pred.resets == 2 and pred.frames == 1
    back = msgs[11]
    back.t = 0.0  # sim time went backwards: a simulator reset
    pred.step(back)
    assert pred.resets == 3


def test_frames_of_the_wrong_size_or_layout_are_skipped_not_fatal(small_checkpoint):
    ckpt, _, ds = small_checkpoint
    pred = IntentPredictor(Settings(), ckpt)
    assert pred.step(Features(t=0.0, f=np.zeros(5, np.float32), valid=np.ones(5, bool))) is None
    good = frames(ds, 0, placement_id=1)[0]
    assert pred.step(Features(t=0.0, f=good.f, valid=good.valid, layout=99)) is None
    assert pred.skipped == 2
    all_invalid = Features(t=0.1, f=np.full(good.f.shape, np.nan, np.float32), valid=np.zeros(good.f.shape, bool))
    assert isinstance(pred.step(all_invalid), Heatmap)


def test_a_checkpoint_for_another_grid_is_refused(small_checkpoint):
    ckpt, _, _ = small_checkpoint
    with pytest.raises(ValueError, match="grid"):
        IntentPredictor(Settings(grid={"n": 10, "m": 20}), ckpt)
    with pytest.raises(ValueError, match="grid.cell"):
        IntentPredictor(Settings(grid={"cell": 0.1}), ckpt)


def test_a_long_rest_keeps_resetting_the_state_so_the_map_never_grows_confident_about_nothing():
    settings = Settings()
    confident_without_rule = []
    for participant in range(10):
        with_rule = IntentPredictor(settings)  # the shipped checkpoint
        without = IntentPredictor(Settings(intent={"rest_window_s": 1e6}))
        rest = frames_at_rest(settings, participant, seconds=20.0)
        p_hat = [with_rule.step(m).p_hat for m in rest]
        assert with_rule.rest_resets >= 10, participant  # about one per rest window
        assert max(p_hat) < settings.planner.gamma, participant
        if max(without.step(m).p_hat for m in rest) > settings.planner.gamma:
            confident_without_rule.append(participant)
    # what the rule prevents: over a long rest the hidden state drifts until the robot would move
    assert len(confident_without_rule) >= 3, confident_without_rule


def test_a_reach_is_never_mistaken_for_rest(small_checkpoint):
    ckpt, _, ds = small_checkpoint
    pred = IntentPredictor(Settings(), ckpt)
    for p in range(len(ds)):
        pred.reset()
        for m in frames(ds, p, placement_id=p):
            pred.step(m)
    assert pred.rest_resets == 0  # training sequences hold under a second of rest before the reach


def frames_at_rest(settings, participant, seconds):
    """Feature frames of a simulated participant resting at the table, through truth-mode perception."""
    perception = PerceptionCore(settings)
    perception.reset(seed=participant)
    person = PersonSource(settings, participant_seed=participant, placement_id=1)
    harness = Lockstep(settings, person, features=perception.on_skeleton, detection=None, intent=None, planner=None)
    return [f for rec in harness.run_until(seconds, dt=person.dt) for f in rec.features]

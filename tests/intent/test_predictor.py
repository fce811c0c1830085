"""The intent core answers every feature frame with a heatmap, and resets only on what it observes."""
import numpy as np
import pytest
import torch

from services.intent.predictor import IntentPredictor
from shared.contract.messages import Features, Heatmap
from shared.runtime.config import Settings
from studies.intent.train import body_frames

torch.set_num_threads(1)


def frames(ds, s, t_offset=0.0, **fields):
    sl = ds.frames(s)
    return [Features(t=float(t) + t_offset, f=f, valid=v, layout=1, **fields)
            for t, f, v in zip(ds.t[sl], ds.f[sl], ds.valid[sl])]


def weighted(maps, h, eps):
    w = (1.0 - eps) ** np.arange(h)
    return np.stack([sum(w[i] * maps[k - i] for i in range(min(h, k + 1))) / h for k in range(len(maps))])


def test_one_heatmap_per_frame_stamped_with_its_t_equal_to_whole_session_inference(small_checkpoint):
    ckpt, _, ds = small_checkpoint
    settings = Settings(intent={"rest_window_s": 1e6, "rest_gate": False})  # one sequence, one batch call
    pred = IntentPredictor(settings, ckpt)
    out = [pred.step(msg) for msg in frames(ds, 0)]
    assert all(isinstance(h, Heatmap) for h in out)
    assert [h.t for h in out] == [float(t) for t in ds.t[ds.frames(0)]]
    f, valid = body_frames(ds, 0, ckpt.body, ckpt.cues)
    with torch.inference_mode():
        whole = ckpt.build()(torch.from_numpy(ckpt.normalizer.transform(f, valid))[None])[0][0].numpy()
    np.testing.assert_allclose(np.stack([h.p for h in out]), whole, atol=1e-5)
    np.testing.assert_allclose(np.stack([h.p_bar for h in out]), weighted(whole, settings.intent.history,
                                                                          settings.intent.decay), atol=1e-5)
    last = out[-1]
    assert last.p_hat == pytest.approx(float(last.p_bar.max()), rel=1e-6)
    assert tuple(last.cell) == np.unravel_index(np.argmax(last.p_bar), last.p_bar.shape)
    Heatmap.decode(last.encode())  # valid on the wire


def test_every_heatmap_carries_the_episode_begun_by_the_last_reset(small_checkpoint):
    ckpt, _, ds = small_checkpoint
    pred = IntentPredictor(Settings(intent={"gap_reset_s": 0.5}), ckpt)
    msgs = frames(ds, 1)
    first = [pred.step(m) for m in msgs[:20]]
    later = [pred.step(Features(t=m.t + 5.0, f=m.f, valid=m.valid, layout=1)) for m in msgs[20:40]]  # after a gap
    assert {h.episode for h in first} == {1} and {h.episode for h in later} == {2}


def test_a_gap_resets_the_model_and_starts_an_episode_time_going_back_also_forgets_the_person(small_checkpoint):
    ckpt, _, ds = small_checkpoint
    msgs = frames(ds, 2)
    pred = IntentPredictor(Settings(intent={"gap_reset_s": 0.5, "rest_window_s": 1e6}), ckpt)
    for m in msgs[:10]:
        pred.step(m)
    assert (pred.resets, pred.episode, pred.frames) == (1, 1, 10)
    late = msgs[10]
    late.t = msgs[9].t + 0.6
    pred.step(late)
    assert (pred.resets, pred.episode, pred.frames) == (2, 2, 1)
    assert pred.body.reference("head") is not None
    back = msgs[11]
    back.t = 0.0  # sim time went backwards: a simulator reset, maybe a new person
    pred.step(back)
    assert pred.resets == 3
    np.testing.assert_allclose(pred.body.reference("head"), back.f[9:12], atol=1e-6)  # its only sample


def test_a_resting_palm_keeps_resetting_the_state(small_checkpoint):
    ckpt, _, ds = small_checkpoint
    pred = IntentPredictor(Settings(intent={"rest_window_s": 1.0}), ckpt)
    palm = ds.f[ds.frames(0)][0].copy()
    for k in range(150):  # five seconds of a perfectly still person
        pred.step(Features(t=k / 30, f=palm, valid=np.isfinite(palm), layout=1))
    assert 4 <= pred.rest_resets <= 5 and pred.episode == pred.rest_resets + 1


def still_then_moving(ds, palm_shift, still_s=2.0, hz=30):
    """A person frozen in a frame of session 0's reach (the palm over the table), for ``still_s``,
    then frames whose palm is moved by ``palm_shift(k)`` (k = 0, 1, ... after the rest)."""
    from shared.contract.features import FEATURE_INDEX

    sl = ds.frames(0)
    base = ds.f[sl][len(ds.t[sl]) // 2].copy()
    idx = [FEATURE_INDEX[f"palm.{a}"] for a in "xyz"]
    out = [Features(t=k / hz, f=base.copy(), valid=np.isfinite(base), layout=1) for k in range(int(still_s * hz))]
    for k in range(30):
        f = base.copy()
        f[idx] += palm_shift(k)
        out.append(Features(t=still_s + k / hz, f=f, valid=np.isfinite(f), layout=1))
    return out


def test_no_placement_is_under_way_while_the_palm_rests_whatever_the_pose(small_checkpoint):
    ckpt, _, ds = small_checkpoint
    msgs = still_then_moving(ds, lambda k: np.zeros(3), still_s=3.0)
    on, off = IntentPredictor(Settings(), ckpt), IntentPredictor(Settings(intent={"rest_gate": False}), ckpt)
    gated, ungated = [on.step(m) for m in msgs], [off.step(m) for m in msgs]
    settled = slice(20, None)  # from a gate window (0.5 s) on
    assert all(h.p_hat == 0.0 and not h.p_bar.any() for h in gated[settled])
    assert min(h.p_hat for h in ungated[settled]) > 0.0  # the model alone does see a placement
    assert on.gated == sum(h.p_hat == 0.0 for h in gated) and off.gated == 0  # the status's count
    for a, b in zip(gated, ungated):  # the raw map and the cell are the model's either way
        np.testing.assert_array_equal(a.p, b.p)
        assert a.cell == b.cell
    assert all(h.p_hat > 0.0 for h in gated[:12])  # before a whole window has passed it does not know


def test_the_rest_gate_opens_as_the_hand_sets_off_and_not_for_one_swapped_keypoint(small_checkpoint):
    ckpt, _, ds = small_checkpoint
    pred = IntentPredictor(Settings(), ckpt)
    reach = still_then_moving(ds, lambda k: np.array([-0.02 * k, 0.0, 0.0]))  # 0.6 m/s towards the robot
    out = [pred.step(m) for m in reach]
    opened = next(k for k, h in enumerate(out[60:]) if h.p_hat > 0.0)
    # the median of the last three positions passes 0.10 m once the sixth frame (0.10 m) is two frames old
    assert opened <= 8, opened
    swap = np.zeros(3)
    pred = IntentPredictor(Settings(), ckpt)
    jump = still_then_moving(ds, lambda k: np.array([0.3, 0.0, 0.0]) if k == 3 else swap)
    out = [pred.step(m) for m in jump]
    assert all(h.p_hat == 0.0 for h in out[40:])


def test_frames_of_the_wrong_size_or_layout_are_skipped_not_fatal(small_checkpoint):
    ckpt, _, ds = small_checkpoint
    pred = IntentPredictor(Settings(), ckpt)
    assert pred.step(Features(t=0.0, f=np.zeros(5, np.float32), valid=np.ones(5, bool))) is None
    good = frames(ds, 0)[0]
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


def test_a_checkpoint_with_reach_cues_takes_perceptions_frames_and_appends_the_cues_itself(sessions, tmp_path):
    from services.intent.checkpoint import Checkpoint
    from services.intent.reach import CUE_NAMES
    from studies.intent.train import TrainConfig, train_model

    ckpt, _ = train_model(sessions, sessions, TrainConfig(epochs=1, hidden=16, cues=True), progress=False)
    ckpt.save(tmp_path / "cues.pt")
    ckpt = Checkpoint.load(tmp_path / "cues.pt")
    assert ckpt.normalizer.feature_size == sessions.f.shape[1] + len(CUE_NAMES) and ckpt.cues["grid_centre"]
    pred = IntentPredictor(Settings(intent={"rest_window_s": 1e6}), ckpt)
    out = [pred.step(msg) for msg in frames(sessions, 0)]  # the contract's 34 entries, as perception sends them
    assert pred.skipped == 0 and all(isinstance(h, Heatmap) for h in out)
    f, valid = body_frames(sessions, 0, ckpt.body, ckpt.cues)
    with torch.inference_mode():
        whole = ckpt.build()(torch.from_numpy(ckpt.normalizer.transform(f, valid))[None])[0][0].numpy()
    np.testing.assert_allclose(np.stack([h.p for h in out]), whole, atol=1e-5)


def test_with_intent_posterior_each_heatmap_carries_the_posteriors_mass_within_the_planners_tolerance(small_checkpoint):
    """`Heatmap.p_within` is the per-cell posterior behind p_bar (services/intent/posterior.py) summed
    over the planner's tolerance box around the argmax; None unless intent.posterior is on."""
    from services.intent.posterior import CellPosterior

    ckpt, _, ds = small_checkpoint
    settings = Settings(intent={"posterior": True}, planner={"tol_x_cells": 1, "tol_y_cells": 2})
    on = [IntentPredictor(settings, ckpt).step(msg) for msg in frames(ds, 0)]
    off = [IntentPredictor(Settings(), ckpt).step(msg) for msg in frames(ds, 0)]
    assert all(h.p_within is None for h in off)
    posterior = CellPosterior.of(ckpt)
    for h in on[::10]:
        expected = posterior.within(posterior(h.p_bar)[0], tuple(h.cell), (1, 2))
        assert h.p_within == pytest.approx(min(expected, 1.0), abs=1e-6)
    within = np.array([h.p_within for h in on])
    assert within.min() >= 0.0 and within.max() <= 1.0 and within.max() > within.min()  # it follows the map
    Heatmap.decode(on[-1].encode())  # valid on the wire

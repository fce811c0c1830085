"""Dataset format, participant split, seeded training with early stopping, and the evaluation metrics."""
import numpy as np
import pytest
import torch

from studies.intent.data import PlacementSet, make_batch
from studies.intent.evaluate import POINT_NAMES, markdown_tables, point_indices, score, weighted_maps
from services.intent.model import FeatureNormalizer
from studies.intent.train import TrainConfig, feature_columns, train_model, train_on
from shared.contract.features import FEATURE_SIZE, GROUP_SLICE, VELOCITY_SLICE

from tests.intent.synthetic import synthetic_set

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def synth() -> PlacementSet:
    return synthetic_set(participants=10, per_participant=6, seed=0)


def test_dataset_file_round_trips_every_field(tmp_path, synth):
    synth.save(tmp_path / "d.npz")
    back = PlacementSet.load(tmp_path / "d.npz")
    assert len(back) == len(synth) == 60
    np.testing.assert_array_equal(back.f, synth.f)  # NaNs in the same places
    np.testing.assert_array_equal(back.valid, synth.valid)
    np.testing.assert_array_equal(back.offsets, synth.offsets)
    np.testing.assert_array_equal(back.cell, synth.cell)
    assert back.grid == synth.grid and back.meta == synth.meta
    assert back.feature_size == FEATURE_SIZE


def test_split_by_participant_never_shares_a_participant_between_parts(synth):
    tr, va, te = synth.split_by_participant(seed=0)
    assert len(tr) + len(va) + len(te) == len(synth)
    people = [set(synth.participant[idx]) for idx in (tr, va, te)]
    assert people[0].isdisjoint(people[1]) and people[0].isdisjoint(people[2]) and people[1].isdisjoint(people[2])
    assert all(len(p) >= 1 for p in people)
    assert [list(x) for x in synth.split_by_participant(seed=0)] == [list(x) for x in (tr, va, te)]


def test_batch_pads_sequences_and_holds_c_t_scaled_labels(synth):
    sub = synth.subset([0, 1, 2])
    norm = FeatureNormalizer.fit(sub.f, sub.valid)
    b = make_batch(sub, norm)
    L = int(sub.lengths.max())
    assert b.x.shape == (3, L, 2 * FEATURE_SIZE) and b.labels.shape == (3, L, 5, 10)
    short = int(np.argmin(sub.lengths))
    assert (b.labels[short, sub.lengths[short]:] == 0).all()
    last = sub.lengths[0] - 1
    assert b.labels[0, last].max().item() == pytest.approx(1 - np.exp(-5 * last / sub.lengths[0]), rel=1e-5)
    assert b.labels[0, last].flatten().argmax().item() == sub.cell[0][0] * 10 + sub.cell[0][1]


def test_ablation_groups_select_gesture_or_gaze_entries_with_their_velocities(synth):
    gesture = feature_columns(synth, "gesture")
    gaze = feature_columns(synth, "gaze")
    want = [k for g in ("palm", "elbow", "shoulder") for s in (GROUP_SLICE[g], VELOCITY_SLICE[g])
            for k in range(s.start, s.stop)]
    assert sorted(gesture) == sorted(want) and len(gesture) == 18
    assert len(gaze) == 16 and set(gaze).isdisjoint(gesture)
    assert len(feature_columns(synth, "all")) == FEATURE_SIZE


def test_training_is_reproducible_from_its_seed(synth):
    tr, va, _ = synth.split_by_participant(0)
    cfg = TrainConfig(epochs=3, hidden=16, seed=7)
    a, _ = train_model(synth.subset(tr), synth.subset(va), cfg, progress=False)
    b, _ = train_model(synth.subset(tr), synth.subset(va), cfg, progress=False)
    for k in a.state_dict:
        torch.testing.assert_close(a.state_dict[k], b.state_dict[k], atol=0, rtol=0)
    c, _ = train_model(synth.subset(tr), synth.subset(va), TrainConfig(epochs=3, hidden=16, seed=8), progress=False)
    assert any(not torch.equal(a.state_dict[k], c.state_dict[k]) for k in a.state_dict)


def test_early_stopping_keeps_the_best_validation_epoch(synth):
    tr, va, _ = synth.split_by_participant(0)
    ckpt, hist = train_model(synth.subset(tr), synth.subset(va), TrainConfig(epochs=400, patience=5, lr=3e-2),
                             progress=False)
    run = ckpt.metrics["epochs_run"]
    assert run < 400  # stopped early
    assert ckpt.metrics["best_epoch"] == int(np.argmin(hist["val"]))
    assert run - 1 - ckpt.metrics["best_epoch"] == 5
    assert ckpt.metrics["val_loss"] == pytest.approx(min(hist["val"]))


def test_training_learns_where_synthetic_placements_land_on_held_out_participants(synth):
    ckpt, hist = train_on(synth, TrainConfig(epochs=60, patience=20), progress=False)
    assert hist["val"][ckpt.metrics["best_epoch"]] < 0.5 * hist["val"][0]
    test = ckpt.metrics["test"]["p"]
    assert test["release"]["mean_err_cells"] < 1.5  # chance is ~4 cells on 5x10
    assert test["release"]["within_tol"] >= 0.8
    assert test["release"]["mean_err_cells"] < test["25%"]["mean_err_cells"]


def test_a_10_by_20_grid_trains_and_decodes_to_10_by_20_maps():
    ds = synthetic_set(n=10, m=20, cell=0.04, participants=6, per_participant=4, seed=1)
    ckpt, hist = train_on(ds, TrainConfig(epochs=8, hidden=32), progress=False)
    assert ckpt.shape == (10, 20)
    assert hist["train"][-1] < hist["train"][0]
    maps, _ = ckpt.build()(torch.zeros(1, 4, ckpt.normalizer.input_size))
    assert maps.shape == (1, 4, 10, 20)


def test_scores_match_hand_made_predictions():
    # two trajectories of 8 frames on a 5x10 grid, true cells (2, 3) and (0, 0)
    ds = PlacementSet.from_trajectories(
        [{"f": np.zeros((8, 1)), "valid": np.ones((8, 1), bool), "t": np.arange(8) / 30, "cell": c,
          "pos": (0, 0, 0), "participant": k, "t0": 1, "arrive": 5, "release": 6} for k, c in enumerate([(2, 3), (0, 0)])],
        {"n": 5, "m": 10})
    maps = [np.zeros((8, 5, 10)), np.zeros((8, 5, 10))]
    maps[0][:, 2, 3] = 1  # always right
    maps[1][:, 1, 2] = 1  # off by (1, 2): sqrt(5), but within tolerance
    maps[1][5, 4, 0] = 2  # at 100 % of the reach (frame 5): off by (4, 0)
    s = score(maps, ds)
    assert s["50%"]["mean_err_cells"] == pytest.approx(np.sqrt(5) / 2)
    assert s["50%"]["top1"] == 0.5 and s["50%"]["within_tol"] == 1.0
    assert s["100%"]["mean_err_cells"] == pytest.approx(2.0) and s["100%"]["within_tol"] == 0.5
    assert point_indices(8, 1, 5, 6) == [2, 3, 4, 5, 6]
    assert s["release"]["mean_err_cells"] == pytest.approx(np.sqrt(5) / 2)
    assert set(POINT_NAMES) <= set(s)
    assert "| a |" in markdown_tables([("a", s)])


def test_weighted_maps_match_the_online_weighted_prediction():
    from services.intent.labels import WeightedPrediction

    rng = np.random.default_rng(0)
    maps = rng.random((12, 5, 10)).astype(np.float32)
    wp = WeightedPrediction(4, 0.2)
    online = np.stack([wp.push(p)[0] for p in maps])
    np.testing.assert_allclose(weighted_maps(maps, 4, 0.2), online, rtol=1e-5, atol=1e-6)

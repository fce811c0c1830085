"""The shipped checkpoint fits the default pipeline and meets the issue's targets on test participants."""
import pytest
import torch

from services.intent.checkpoint import DEFAULT_CHECKPOINT, Checkpoint, find_checkpoint
from studies.intent.data import split_participants
from studies.intent.dataset import DATASETS, generate, participant_ids
from studies.intent.evaluate import evaluate_model
from shared.contract.features import FEATURE_SIZE, LAYOUT_VERSION

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def shipped() -> Checkpoint:
    assert DEFAULT_CHECKPOINT.is_file(), "services/intent/checkpoints/default.pt must ship with the repo"
    return Checkpoint.load(DEFAULT_CHECKPOINT)


def test_the_shipped_checkpoint_is_small_and_fits_the_default_grid_and_feature_layout(shipped):
    assert DEFAULT_CHECKPOINT.stat().st_size < 1_000_000
    assert shipped.shape == (5, 10) and shipped.arch == "gru"
    assert shipped.normalizer.feature_size == FEATURE_SIZE and shipped.layout == LAYOUT_VERSION
    assert find_checkpoint(None, 5, 10) == DEFAULT_CHECKPOINT
    assert shipped.dataset["name"] == "large" and shipped.train["seed"] == 0
    assert {"val", "test", "best_epoch", "val_loss"} <= set(shipped.metrics)


def test_the_shipped_checkpoint_meets_the_targets_on_the_test_participants(shipped):
    spec = DATASETS[shipped.dataset["name"]]
    _, _, test_people = split_participants(participant_ids(spec), seed=shipped.train["split_seed"])
    test = generate(spec, progress=False, only_participants=set(int(p) for p in test_people))
    assert len(test) == shipped.metrics["test"]["p"]["n_trajectories"]
    res = evaluate_model(shipped.build(), shipped.normalizer, test)["p"]
    assert res["50%"]["mean_err_cells"] <= 1.5
    assert res["release"]["mean_err_cells"] <= 0.5
    assert res["75%"]["within_tol"] >= 0.9
    assert res["25%"]["mean_err_cells"] > res["release"]["mean_err_cells"]  # it gets surer as the reach unfolds


def test_a_10_by_20_checkpoint_ships_too_and_serves_10_by_20_heatmaps():
    from services.intent.checkpoint import CHECKPOINT_DIR
    from studies.intent.dataset import record_placement
    from services.intent.predictor import IntentPredictor
    from shared.runtime.config import Settings
    from shared.contract.messages import Features, Heatmap

    settings = Settings(grid={"n": 10, "m": 20, "cell": 0.04})
    assert find_checkpoint(None, 10, 20) == CHECKPOINT_DIR / "grid_10x20.pt"
    pred = IntentPredictor(settings)
    tr = record_placement(settings, participant_seed=99, placement_seed=0, cell=(7, 15), sensing_seed=1)
    out = [pred.step(Features(t=float(t), f=f, valid=v, placement_id=1)) for t, f, v in zip(tr["t"], tr["f"], tr["valid"])]
    assert all(h.p.shape == (10, 20) for h in out)
    Heatmap.decode(out[-1].encode())
    i, j = out[tr["release"]].cell
    assert abs(i - 7) <= 1 and abs(j - 15) <= 2  # a placement by an unseen participant, read at release

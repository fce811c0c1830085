"""The shipped checkpoints fit the pipeline and read people they have never seen: every rest style
stays quiet, a left-handed person is read as well as a right-handed one."""
import numpy as np
import pytest
import torch

from services.intent.checkpoint import CHECKPOINT_DIR, DEFAULT_CHECKPOINT, Checkpoint, find_checkpoint
from services.intent.predictor import IntentPredictor
from services.robot_sim.person_style import RESTS, PersonStyle
from shared.contract.features import FEATURE_SIZE, LAYOUT_VERSION
from shared.contract.messages import Features, Heatmap
from shared.runtime.config import Settings
from studies.intent.sessions import EVEN_RESTS, record_session

torch.set_num_threads(1)
#: participants of no recorded set (those draw seeds from 3_100_000 upwards)
UNSEEN = 900_000


@pytest.fixture(scope="module")
def shipped() -> Checkpoint:
    assert DEFAULT_CHECKPOINT.is_file(), "services/intent/checkpoints/default.pt must ship with the repo"
    return Checkpoint.load(DEFAULT_CHECKPOINT)


def heatmaps(settings, rec):
    pred = IntentPredictor(settings)
    return [pred.step(Features(t=float(t), f=f, valid=v)) for t, f, v in zip(rec["t"], rec["f"], rec["valid"])]


def test_the_shipped_checkpoint_is_small_and_fits_the_default_grid_and_feature_layout(shipped):
    assert DEFAULT_CHECKPOINT.stat().st_size < 1_000_000
    assert shipped.shape == (5, 10) and shipped.arch == "gru"
    assert shipped.normalizer.feature_size == FEATURE_SIZE and shipped.layout == LAYOUT_VERSION
    assert find_checkpoint(None, 5, 10) == DEFAULT_CHECKPOINT
    assert shipped.body["window_s"] > 0 and shipped.train["mirror"] is True
    assert {"best_epoch", "val_loss"} <= set(shipped.metrics)


def test_the_shipped_model_is_trained_on_the_whole_population_and_the_held_out_report_on_its_core():
    from services.intent.checkpoint import CORE_CHECKPOINT
    from studies.intent.sessions import CORE, HELD_OUT, SETS

    shipped, core = Checkpoint.load(DEFAULT_CHECKPOINT), Checkpoint.load(CORE_CHECKPOINT)
    fine = Checkpoint.load(CHECKPOINT_DIR / "grid_10x20.pt")
    assert SETS[shipped.dataset["train"]].families == SETS[fine.dataset["train"]].families == {}, "every family"
    assert SETS[core.dataset["train"]].families == CORE and SETS[core.dataset["val"]].families == CORE
    for name, family in HELD_OUT.items():  # a held-out family is people the core model never saw
        assert all(not set(labels) & set(CORE[dim]) for dim, labels in family.items()), name
    # the same recipe, so the held-out report says how the shipped model's recipe generalises
    same = ("arch", "hidden", "epochs", "patience", "rest_weight", "mirror", "noise")
    assert {k: shipped.train[k] for k in same} == {k: core.train[k] for k in same}
    assert shipped.shape == core.shape


@pytest.mark.parametrize("rest", RESTS)
def test_a_30_s_rest_of_every_rest_style_never_passes_gamma_so_no_predictive_action_starts(rest):
    settings = Settings()
    for k in range(2):
        style = PersonStyle.draw(UNSEEN + k, within={"rest": rest}, rest_weights=EVEN_RESTS)
        rec = record_session(settings, UNSEEN + k, [], [], final_rest=30.0, sensing_seed=k, style=style)
        p_hat = np.array([h.p_hat for h in heatmaps(settings, rec)])
        # Algorithm 1 starts a predictive action only on a heatmap with p_hat > gamma
        assert p_hat.max() <= settings.planner.gamma, (rest, k, float(p_hat.max()))


def test_a_left_handed_person_is_read_as_well_as_their_right_handed_mirror_image():
    settings = Settings()
    m = settings.grid.m
    cells = [(0, 1), (4, 8), (2, 4), (1, 7), (3, 2)]
    errors = {}
    for side, their_cells in (("right", cells), ("left", [(i, m - 1 - j) for i, j in cells])):
        style = PersonStyle.draw(UNSEEN + 50, within={"stature": "mid", "rest": "table"}).with_overrides(
            {"side": side, "seat_dy": 0.0})
        rec = record_session(settings, UNSEEN + 50, their_cells, [2.0] * len(cells), 2.0, sensing_seed=3, style=style)
        out = heatmaps(settings, rec)
        t = np.array([h.t for h in out])
        err = []
        for cell, (_, start, arrive, release, _) in zip(their_cells, rec["times"]):
            for when in (start + 0.75 * (arrive - start), release):
                got = out[int(np.searchsorted(t, when))].cell
                err.append(np.hypot(got[0] - cell[0], got[1] - cell[1]))
        errors[side] = np.array(err)
    assert errors["left"].mean() <= errors["right"].mean() + 0.3, errors
    assert errors["left"].mean() <= 1.0 and errors["right"].mean() <= 1.0, errors


def test_a_10_by_20_checkpoint_ships_too_and_serves_10_by_20_heatmaps():
    settings = Settings(grid={"n": 10, "m": 20, "cell": 0.04})
    assert find_checkpoint(None, 10, 20) == CHECKPOINT_DIR / "grid_10x20.pt"
    style = PersonStyle.draw(UNSEEN + 60)
    rec = record_session(settings, UNSEEN + 60, [(7, 15)], [2.0], 1.0, sensing_seed=1, style=style)
    out = heatmaps(settings, rec)
    assert all(h.p.shape == (10, 20) for h in out)
    Heatmap.decode(out[-1].encode())
    t = np.array([h.t for h in out])
    i, j = out[int(np.searchsorted(t, rec["times"][0][3]))].cell  # at the release
    assert abs(i - 7) <= 1 and abs(j - 15) <= 2

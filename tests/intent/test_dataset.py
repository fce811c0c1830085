"""The dataset generator records simulated placements through perception's truth path, reproducibly."""
import numpy as np
import pytest

from studies.intent.dataset import DATASETS, DatasetSpec, generate, load_or_generate, record_placement
from shared.contract.features import FEATURE_INDEX, FEATURE_SIZE, LAYOUT_VERSION
from shared.runtime.config import Settings


@pytest.fixture(scope="module")
def tiny():
    return generate(DATASETS["tiny"], progress=False)


def test_the_same_seed_gives_the_same_dataset_and_another_seed_a_different_one(tiny):
    again = generate(DATASETS["tiny"], progress=False)
    np.testing.assert_array_equal(again.f, tiny.f)
    np.testing.assert_array_equal(again.cell, tiny.cell)
    other = generate(DatasetSpec(participants=4, placements=12, seed=8), progress=False)
    assert not np.array_equal(other.cell, tiny.cell)


def test_trajectories_run_from_the_placement_request_past_the_release_with_events_in_order(tiny):
    assert len(tiny) == 12 and len(np.unique(tiny.participant)) == 4
    assert tiny.feature_size == FEATURE_SIZE and tiny.meta["layout"] == LAYOUT_VERSION
    for p in range(len(tiny)):
        t = tiny.t[tiny.frames(p)]
        assert 0.0 <= t[0] < 0.1  # t is relative to the placement request; first frame right after it
        assert np.all(np.diff(t) > 0)
        assert 0 < tiny.t0[p] < tiny.arrive[p] < tiny.release[p] < len(t) - 1
        plan = tiny.meta["plans"][p]
        for name, idx in (("t_start", tiny.t0[p]), ("t_arrive", tiny.arrive[p]), ("t_release", tiny.release[p])):
            event = plan[name] - plan["t_request"]
            assert t[idx - 1] < event <= t[idx] + 1e-9  # the first frame at or after the event
        assert plan["cell"] == list(tiny.cell[p])


def test_the_true_cell_is_where_the_cube_rests_and_the_palm_ends_above_it(tiny):
    s = Settings()
    for p in range(len(tiny)):
        assert s.grid.cell_of(*tiny.pos[p][:2]) == tuple(tiny.cell[p])
        f = tiny.f[tiny.frames(p)]
        valid = tiny.valid[tiny.frames(p)]
        k = tiny.release[p]
        x, y = FEATURE_INDEX["palm.x"], FEATURE_INDEX["palm.y"]
        near = [i for i in range(k - 3, k + 1) if valid[i, x] and valid[i, y]]
        palm = np.mean([f[i, [x, y]] for i in near], axis=0)
        assert np.linalg.norm(palm - tiny.pos[p][:2]) < 0.08  # sensing noise is ~2 cm


def test_features_carry_perception_noise_and_dropouts(tiny):
    assert 0.0 < 1.0 - tiny.valid.mean() < 0.2
    assert np.isnan(tiny.f[~tiny.valid]).all() and np.isfinite(tiny.f[tiny.valid]).all()
    s = Settings()
    clean = record_placement(s.model_copy(update={"perception": s.perception.model_copy(update={
        "sensing": s.perception.sensing.model_copy(update={
            "keypoint_noise_m": 0.0, "head_noise_deg": 0.0, "dropout_prob": 0.0, "frame_drop_prob": 0.0,
            "swap_prob": 0.0})})}), participant_seed=1, placement_seed=0, cell=(2, 3), sensing_seed=0)
    noisy = record_placement(s, participant_seed=1, placement_seed=0, cell=(2, 3), sensing_seed=0)
    assert clean["valid"].all()
    assert len(noisy["f"]) <= len(clean["f"])
    assert clean["cell"] == noisy["cell"] == (2, 3)


def test_the_dataset_is_cached_and_follows_the_configured_grid(tmp_path):
    s = Settings(grid={"n": 10, "m": 20, "cell": 0.04})
    ds = load_or_generate("tiny", s, cache_dir=tmp_path, progress=False)
    assert ds.shape == (10, 20) and (tmp_path / "tiny_10x20.npz").is_file()
    assert ds.cell[:, 0].max() < 10 and ds.cell[:, 1].max() < 20
    again = load_or_generate("tiny", s, cache_dir=tmp_path, progress=False)
    np.testing.assert_array_equal(again.f, ds.f)


def test_a_cached_dataset_recorded_with_other_person_or_perception_code_is_recorded_again(tmp_path):
    ds = load_or_generate("tiny", cache_dir=tmp_path, progress=False)
    ds.meta["sources"] = "stale"
    ds.f[:] = 0.0
    ds.save(tmp_path / "tiny_5x10.npz")
    again = load_or_generate("tiny", cache_dir=tmp_path, progress=False)
    assert again.meta["sources"] != "stale" and np.any(again.f != 0.0)

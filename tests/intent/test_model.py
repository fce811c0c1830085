"""The model decodes any configured grid and its incremental inference equals whole-sequence inference."""
import numpy as np
import pytest
import torch

from services.intent.checkpoint import Checkpoint, find_checkpoint
from services.intent.model import CausalTransformer, FeatureNormalizer, IntentGRU

torch.set_num_threads(1)


@pytest.mark.parametrize("n,m", [(5, 10), (10, 20), (3, 7)])
def test_decoder_produces_an_n_by_m_map_of_probabilities(n, m):
    torch.manual_seed(0)
    model = IntentGRU(input_size=12, n=n, m=m).eval()
    maps, h = model(torch.randn(2, 9, 12))
    assert maps.shape == (2, 9, n, m)
    assert h.shape == (1, 2, 64)
    assert (maps > 0).all() and (maps < 1).all()


def _whole_and_stepped(model, x):
    """The maps of a whole-sequence pass, and those of one `step` per frame carrying the state."""
    with torch.no_grad():
        whole, _ = model(x)
        state, steps = None, []
        for t in range(x.shape[1]):
            p, state = model.step(x[:, t], state)
            steps.append(p)
    return whole, torch.stack(steps, 1)


@pytest.mark.parametrize("n,m", [(5, 10), (10, 20)])
def test_incremental_gru_inference_equals_whole_sequence_inference(n, m):
    torch.manual_seed(1)
    model = IntentGRU(input_size=20, n=n, m=m, layers=2).eval()
    x = torch.randn(1, 40, 20)
    whole, stepped = _whole_and_stepped(model, x)
    torch.testing.assert_close(stepped, whole, atol=1e-6, rtol=1e-5)


def test_incremental_transformer_inference_equals_whole_sequence_inference_also_past_its_window():
    torch.manual_seed(2)
    model = CausalTransformer(input_size=10, n=5, m=10, max_len=16).eval()
    x = torch.randn(1, 24, 10)
    whole, stepped = _whole_and_stepped(model, x)
    torch.testing.assert_close(stepped, whole, atol=1e-5, rtol=1e-4)


def test_normaliser_standardises_valid_entries_and_zeroes_invalid_or_nan_ones():
    f = np.array([[1.0, 10.0], [3.0, np.nan], [5.0, 30.0]], np.float32)
    valid = np.array([[True, True], [True, False], [False, True]])
    norm = FeatureNormalizer.fit(f, valid)
    np.testing.assert_allclose(norm.mean, [2.0, 20.0])
    np.testing.assert_allclose(norm.std, [1.0, 10.0])
    x = norm.transform(f, valid)
    assert x.shape == (3, 4) and np.isfinite(x).all()
    np.testing.assert_allclose(x[:, :2], [[-1, -1], [1, 0], [0, 1]])
    np.testing.assert_array_equal(x[:, 2:], valid.astype(np.float32))
    # an entry flagged valid that is not finite is treated as invalid
    assert norm.transform(np.array([np.inf, 20.0], np.float32), np.array([True, True]))[2] == 0.0


def test_normaliser_selects_columns_for_ablations():
    f = np.arange(12, dtype=np.float32).reshape(3, 4)
    norm = FeatureNormalizer.fit(f, np.ones_like(f, bool), columns=np.array([1, 3]))
    assert norm.input_size == 4 and norm.feature_size == 4
    np.testing.assert_allclose(norm.transform(f, np.ones_like(f, bool))[:, :2], [[-1.2247449, -1.2247449], [0, 0], [1.2247449, 1.2247449]], rtol=1e-5)


def test_checkpoint_round_trips_weights_normalisation_and_config(tmp_path):
    torch.manual_seed(3)
    model = IntentGRU(input_size=6, n=5, m=10).eval()
    norm = FeatureNormalizer(np.ones(3, np.float32), 2 * np.ones(3, np.float32), np.arange(3), 3)
    ck = Checkpoint("gru", model.kwargs, model.state_dict(), norm, {"n": 5, "m": 10, "cell": 0.08},
                    train={"seed": 3}, metrics={"val_loss": 1.5})
    ck.save(tmp_path / "a.pt")
    back = Checkpoint.load(tmp_path / "a.pt")
    assert back.shape == (5, 10) and back.train["seed"] == 3 and back.metrics["val_loss"] == 1.5
    np.testing.assert_array_equal(back.normalizer.std, norm.std)
    x = torch.randn(1, 5, 6)
    with torch.no_grad():
        torch.testing.assert_close(back.build()(x)[0], model(x)[0])
    assert find_checkpoint(tmp_path / "a.pt", 5, 10) == tmp_path / "a.pt"
    with pytest.raises(FileNotFoundError):
        find_checkpoint(tmp_path / "missing.pt", 5, 10)

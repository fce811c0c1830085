"""Fixtures of the intent tests: a small checkpoint trained on synthetic placements."""
import pytest
import torch

from studies.intent.train import TrainConfig, train_on

from tests.intent.synthetic import synthetic_set


@pytest.fixture(scope="session")
def small_checkpoint(tmp_path_factory):
    """(checkpoint, its file, the synthetic set it was trained on), a few seconds of training."""
    torch.set_num_threads(1)
    ds = synthetic_set(participants=6, per_participant=5, seed=3)
    ckpt, _ = train_on(ds, TrainConfig(epochs=15, hidden=32), progress=False)
    path = tmp_path_factory.mktemp("intent") / "small.pt"
    ckpt.save(path)
    return ckpt, path, ds

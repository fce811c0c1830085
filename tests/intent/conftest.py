"""Fixtures of the intent tests: recorded sessions of simulated participants and a small checkpoint."""
import pytest
import torch

from shared.runtime.config import Settings
from studies.intent.sessions import SetSpec, generate
from studies.intent.train import TrainConfig, train_model


@pytest.fixture(scope="session")
def sessions():
    """Three participants (anyone of the population), three placements each, through perception."""
    return generate(SetSpec(participants=3, placements=3, seed=11, families={}, rest_s=(1.0, 3.0),
                            final_rest_s=(2.0, 3.0)), Settings(), progress=False)


@pytest.fixture(scope="session")
def small_checkpoint(sessions, tmp_path_factory):
    """(checkpoint, its file, the sessions it was trained on), a few seconds of training."""
    torch.set_num_threads(1)
    ckpt, _ = train_model(sessions, sessions, TrainConfig(epochs=4, hidden=32), progress=False,
                          dataset_info={"train": "fixture"})
    path = tmp_path_factory.mktemp("intent") / "small.pt"
    ckpt.save(path)
    return ckpt, path, sessions

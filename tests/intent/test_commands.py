"""The training and evaluation commands run end to end and write what they promise."""
import json

import torch

from studies.intent import evaluate, train
from services.intent.checkpoint import Checkpoint

from tests.intent.synthetic import synthetic_set

torch.set_num_threads(1)


def test_train_then_evaluate_with_ablations_writes_a_checkpoint_a_table_and_json(tmp_path, capsys):
    data = tmp_path / "synth.npz"
    synthetic_set(participants=6, per_participant=4, seed=5).save(data)
    out = tmp_path / "model.pt"
    assert train.main(["--data", str(data), "--out", str(out), "--epochs", "4", "--hidden", "16",
                       "--no-progress", "--set", "intent.history=5"]) == 0
    ckpt = Checkpoint.load(out)
    assert ckpt.train["epochs"] == 4 and ckpt.train["hidden"] == 16 and ckpt.train["history"] == 5
    assert "test" in ckpt.metrics and ckpt.metrics["epochs_run"] == 4
    doc, js = tmp_path / "eval.md", tmp_path / "eval.json"
    assert evaluate.main(["--checkpoint", str(out), "--data", str(data), "--ablations", "--doc", str(doc),
                          "--json", str(js), "--no-progress", "--extra", f"{out}=again"]) == 0
    text = doc.read_text()
    for row in ("GRU, all features", "weighted p_bar", "gesture-only", "gaze-only", "causal transformer", "again"):
        assert row in text
    assert "## Targets" in text and "## Observations" in text
    res = json.loads(js.read_text())
    assert res["main"]["p"]["n_trajectories"] == ckpt.metrics["test"]["p"]["n_trajectories"] > 0
    assert res["extra:again"]["p"] == res["main"]["p"]  # the same checkpoint scores the same
    assert "release" in capsys.readouterr().out

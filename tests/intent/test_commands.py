"""The recording, training and evaluation commands run end to end and write what they promise."""
import torch

from services.intent.checkpoint import Checkpoint
from shared.runtime.config import Settings
from studies.intent import evaluate, sessions, train

torch.set_num_threads(1)


def test_record_then_train_writes_a_set_and_a_checkpoint_with_its_configuration(tmp_path, capsys):
    assert sessions.main(["--name", "tiny", "--out", str(tmp_path / "tiny.npz")]) == 0
    assert sessions.SessionSet.load(tmp_path / "tiny.npz").meta["generator"] == "studies.intent.sessions"
    out = tmp_path / "model.pt"
    assert train.main(["--train", "tiny", "--val", "tiny", "--cache", str(tmp_path / "cache"), "--out", str(out),
                       "--epochs", "2", "--hidden", "16", "--mirror", "false", "--no-progress",
                       "--set", "intent.history=5"]) == 0
    ckpt = Checkpoint.load(out)
    assert ckpt.train["epochs"] == 2 and ckpt.train["hidden"] == 16 and ckpt.train["history"] == 5
    assert ckpt.train["mirror"] is False and ckpt.metrics["epochs_run"] == 2
    assert ckpt.dataset["train"] == "tiny" and ckpt.body["window_s"] > 0
    assert "wrote" in capsys.readouterr().out
    curves = tmp_path / "model.curves.png"  # the training curves beside the checkpoint
    assert curves.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and curves.stat().st_size > 5_000


def test_the_report_has_every_family_every_rest_style_and_each_rules_trade_off(small_checkpoint, tmp_path, monkeypatch):
    ckpt, _, ds = small_checkpoint
    # every set of the report is the fixture's sessions: this checks the report, not the model
    monkeypatch.setattr(evaluate, "load_or_generate", lambda *args, **kw: ds)
    families, rests = evaluate.evaluate(ckpt, Settings(),
                                        tmp_path, progress=False)
    doc = tmp_path / "eval.md"
    evaluate.write_doc(doc, ckpt, "small.pt", families, rests, gamma=0.3,
                       shipped=(ckpt, "shipped.pt", families, rests))
    text = doc.read_text()
    assert "`shipped.pt`" in text and "not a held-out test" in text
    for name in list(evaluate.HELD_OUT) + ["core (unseen participants)", "mirrored"] + list(sessions.REST_STYLES):
        assert name in text, name
    for rule in evaluate.RULES:
        assert f"Trade-off of the {rule} rule" in text
    assert "Issue 12's floors" in text
    from studies.intent.plots import evaluation

    png = evaluation(families, 0.3, tmp_path / "eval.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000

"""Intent checkpoints: the model's weights with everything needed to use them.

A checkpoint is a ``torch.save`` of a plain dict (loadable with ``weights_only=True``):
``arch``, ``model_kwargs``, ``state_dict``, ``normalizer`` (mean/std/columns/feature_size),
``grid`` (n, m, cell, ...), ``layout`` (the perception feature layout version it was trained on),
``label`` (s_x, s_y), ``body`` (the `BodyFrame` settings the inputs pass through first; empty for
a model of world-frame features), ``cues`` (the `ReachCues` settings whose cues are appended to
each frame, services/intent/reach.py; empty for a model without them), ``train`` (the training configuration), ``dataset`` (what it was trained on)
and ``metrics`` (validation/test figures written by training).

`find_checkpoint` resolves the checkpoint a service should use: ``intent.checkpoint`` when set, else
the shipped ``checkpoints/default.pt`` when its grid matches, else ``checkpoints/grid_<n>x<m>.pt``.
``default.pt`` is trained on the whole simulated population; ``core_5x10.pt`` (`CORE_CHECKPOINT`) on
its core part only, for the held-out evaluation. `cue_checkpoint` names the shipped models of one cue only (``checkpoints/<cue>_<n>x<m>.pt``, trained
with ``--features gesture`` or ``gaze``), which the case study's features ablation runs.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import nn

from services.intent.model import FeatureNormalizer, build_model

CHECKPOINT_DIR = Path(__file__).resolve().parent / "checkpoints"
DEFAULT_CHECKPOINT = CHECKPOINT_DIR / "default.pt"
#: the shipped recipe trained on the core population only: the model of the held-out evaluation
#: (studies/intent/evaluate.py), which never saw a held-out family; services do not use it
CORE_CHECKPOINT = CHECKPOINT_DIR / "core_5x10.pt"


@dataclass
class Checkpoint:
    arch: str
    model_kwargs: dict[str, Any]
    state_dict: dict[str, torch.Tensor]
    normalizer: FeatureNormalizer
    grid: dict[str, Any]
    layout: int = 1
    label: dict[str, float] = field(default_factory=lambda: {"s_x": 1.0, "s_y": 1.0})
    train: dict[str, Any] = field(default_factory=dict)
    body: dict[str, Any] = field(default_factory=dict)
    cues: dict[str, Any] = field(default_factory=dict)
    dataset: dict[str, Any] = field(default_factory=dict)
    metrics: dict[str, Any] = field(default_factory=dict)

    @property
    def shape(self) -> tuple[int, int]:
        return int(self.grid["n"]), int(self.grid["m"])

    def build(self) -> nn.Module:
        model = build_model(self.arch, **self.model_kwargs)
        model.load_state_dict(self.state_dict)
        model.eval()
        return model

    def save(self, path: str | Path) -> None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        torch.save({
            "format": 1, "arch": self.arch, "model_kwargs": self.model_kwargs,
            "state_dict": {k: v.detach().cpu().clone() for k, v in self.state_dict.items()},
            "normalizer": self.normalizer.to_dict(), "grid": self.grid, "layout": int(self.layout),
            "label": self.label, "train": self.train, "body": self.body, "cues": self.cues, "dataset": self.dataset, "metrics": self.metrics,
        }, path)

    @classmethod
    def load(cls, path: str | Path) -> "Checkpoint":
        d = torch.load(Path(path), map_location="cpu", weights_only=True)
        if not isinstance(d, dict) or d.get("format") != 1:
            raise ValueError(f"{path}: not an intent checkpoint")
        return cls(arch=d["arch"], model_kwargs=dict(d["model_kwargs"]), state_dict=d["state_dict"],
                   normalizer=FeatureNormalizer.from_dict(d["normalizer"]), grid=dict(d["grid"]),
                   layout=int(d.get("layout", 1)), label=dict(d.get("label", {})), train=dict(d.get("train", {})), body=dict(d.get("body", {})),
                   cues=dict(d.get("cues", {})),
                   dataset=dict(d.get("dataset", {})), metrics=dict(d.get("metrics", {})))


def find_checkpoint(path: Path | None, n: int, m: int) -> Path:
    """The checkpoint file for an n x m grid (see the module docstring); FileNotFoundError if none."""
    if path is not None:
        if not Path(path).is_file():
            raise FileNotFoundError(f"intent checkpoint {path} does not exist")
        return Path(path)
    candidates = [DEFAULT_CHECKPOINT, CHECKPOINT_DIR / f"grid_{n}x{m}.pt"]
    for c in candidates:
        if c.is_file():
            try:
                shape = Checkpoint.load(c).shape
            except Exception:
                continue
            if shape == (n, m):
                return c
    raise FileNotFoundError(
        f"no shipped intent checkpoint for a {n}x{m} grid; train one with `python -m studies.intent.train "
        f"--set grid.n={n} --set grid.m={m} [--set grid.cell=...] --out FILE` and set intent.checkpoint=FILE")


def _shipped_for_grid(name: str, what: str, train_options: str, n: int, m: int, note: str = "") -> Path:
    """``checkpoints/<name>_<n>x<m>.pt``; FileNotFoundError naming the ``what`` model and how to train it."""
    path = CHECKPOINT_DIR / f"{name}_{n}x{m}.pt"
    if not path.is_file():
        raise FileNotFoundError(
            f"no shipped {what} intent checkpoint for a {n}x{m} grid{note}; train one with `python -m "
            f"studies.intent.train {train_options}--set grid.n={n} --set grid.m={m} --out {path}`")
    return path


def core_checkpoint(n: int, m: int) -> Path:
    """The shipped core-trained checkpoint for an n x m grid (`CORE_CHECKPOINT` is the 5 x 10 one);
    FileNotFoundError, saying so, for a grid it was not trained on."""
    return _shipped_for_grid("core", "core-trained", "", n, m, f" (only {CORE_CHECKPOINT.name})")


def cue_checkpoint(cue: str, n: int, m: int) -> Path:
    """The shipped checkpoint of a model that sees one cue only (gesture or gaze) on an n x m grid."""
    return _shipped_for_grid(cue, f"{cue}-only", f"--features {cue} ", n, m)

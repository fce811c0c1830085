"""Training command for the intent model (seeded, progress bar, early stopping on validation).

    python -m studies.intent.train --dataset large --out services/intent/checkpoints/default.pt

trains on the training participants of a dataset (``--data FILE.npz`` or a generated ``--dataset``
name, cached under ``--cache``), stops early when the validation loss has not improved for
``--patience`` epochs, keeps the best epoch and writes a checkpoint with its configuration, feature
normalisation and metrics (validation and test, studies/intent/evaluate.py). Same seed, same data,
same checkpoint.
"""
from __future__ import annotations

import argparse
import copy
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from services.intent.checkpoint import Checkpoint
from shared.contract.features import CUES
from studies.intent.data import PlacementSet, make_batch
from services.intent.labels import placement_loss
from services.intent.model import FeatureNormalizer, build_model

#: the feature groups of each ablation: the contract's cues (shared/contract/features.py); each
#: group's velocities (``d_<group>.<axis>``) go with it. Names come from the dataset's meta.
FEATURE_GROUPS = CUES


@dataclass
class TrainConfig:
    arch: str = "gru"
    features: str = "all"  # all | gesture | gaze
    hidden: int = 64
    layers: int = 1
    channels: int = 32
    dropout: float = 0.1
    lr: float = 1e-3
    weight_decay: float = 1e-4
    batch: int = 16
    epochs: int = 300
    patience: int = 30
    seed: int = 0
    split_seed: int = 0
    s_x: float = 1.0
    s_y: float = 1.0
    noise: float = 0.05  # std of the Gaussian noise added to normalised inputs during training
    history: int = 10  # h and eps of the weighted prediction (from intent.history / intent.decay),
    decay: float = 0.1  # recorded for evaluation


def feature_columns(ds: PlacementSet, group: str) -> np.ndarray:
    """Indices of the feature entries of an ablation group (``all``: every entry)."""
    if group == "all":
        return np.arange(ds.feature_size)
    if group not in FEATURE_GROUPS:
        raise ValueError(f"unknown feature group {group!r}; one of all, {', '.join(FEATURE_GROUPS)}")
    names = ds.meta.get("feature_names")
    if not names or len(names) != ds.feature_size:
        raise ValueError("the dataset has no feature names; ablations need them")
    prefixes = FEATURE_GROUPS[group]
    cols = [k for k, name in enumerate(names) if name.removeprefix("d_").split(".")[0] in prefixes]
    if not cols:
        raise ValueError(f"no feature of group {group!r} among {names}")
    return np.asarray(cols, dtype=np.int64)


def train_model(train: PlacementSet, val: PlacementSet, cfg: TrainConfig, progress: bool = True,
                layout: int = 1, dataset_info: dict[str, Any] | None = None) -> tuple[Checkpoint, dict[str, Any]]:
    """Train one model; returns its checkpoint (best validation epoch) and the loss history."""
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    n, m = train.shape
    cols = feature_columns(train, cfg.features)
    norm = FeatureNormalizer.fit(train.f, train.valid, cols)
    tb = make_batch(train, norm, cfg.s_x, cfg.s_y)
    vb = make_batch(val, norm, cfg.s_x, cfg.s_y) if len(val) else tb
    kwargs: dict[str, Any] = dict(input_size=norm.input_size, n=n, m=m, hidden=cfg.hidden, layers=cfg.layers,
                                  channels=cfg.channels, dropout=cfg.dropout)
    if cfg.arch == "transformer":
        kwargs["max_len"] = max(256, int(train.lengths.max()))
    model = build_model(cfg.arch, **kwargs)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    best = (float("inf"), -1, copy.deepcopy(model.state_dict()))
    hist: dict[str, list[float]] = {"train": [], "val": []}
    t_start = time.perf_counter()
    bar = tqdm(range(cfg.epochs), desc=f"train {cfg.arch}/{cfg.features}", disable=not progress,
               file=sys.stderr, leave=False)
    n_valid_in = len(cols)
    for epoch in bar:
        model.train()
        order = torch.from_numpy(rng.permutation(len(tb)))
        total = 0.0
        for s in range(0, len(tb), cfg.batch):
            b = tb.index(order[s:s + cfg.batch])
            x = b.x
            if cfg.noise > 0:
                gen = torch.Generator().manual_seed(int(rng.integers(2**31)))
                noise = torch.randn(x.shape[:-1] + (n_valid_in,), generator=gen) * cfg.noise
                x = x.clone()
                x[..., :n_valid_in] += noise * x[..., n_valid_in:]  # noise only where the entry is valid
            pred, _ = model(x)
            loss = placement_loss(pred, b.labels, b.lengths)
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
            opt.step()
            total += loss.item() * len(b)
        model.eval()
        with torch.no_grad():
            vpred, _ = model(vb.x)
            vloss = float(placement_loss(vpred, vb.labels, vb.lengths))
        hist["train"].append(total / len(tb))
        hist["val"].append(vloss)
        if vloss < best[0]:
            best = (vloss, epoch, copy.deepcopy(model.state_dict()))
        bar.set_postfix(train=f"{total / len(tb):.3f}", val=f"{vloss:.3f}", best=best[1])
        if epoch - best[1] >= cfg.patience:
            break
    bar.close()
    ckpt = Checkpoint(arch=cfg.arch, model_kwargs=kwargs, state_dict=best[2], normalizer=norm,
                      grid=dict(train.grid), layout=layout, label={"s_x": cfg.s_x, "s_y": cfg.s_y},
                      train=asdict(cfg), dataset=dict(dataset_info or {}),
                      metrics={"best_epoch": best[1], "epochs_run": len(hist["val"]), "val_loss": best[0],
                               "train_s": time.perf_counter() - t_start})
    return ckpt, hist


def train_on(ds: PlacementSet, cfg: TrainConfig, progress: bool = True,
             dataset_info: dict[str, Any] | None = None) -> tuple[Checkpoint, dict[str, Any]]:
    """Split ``ds`` by participant (cfg.split_seed), train on train, stop early on val, score val+test."""
    from studies.intent.evaluate import evaluate_model

    tr, va, te = ds.split_by_participant(cfg.split_seed)
    info = {**(dataset_info or {}), "seed": ds.meta.get("seed"), "sources": ds.meta.get("sources"),
            "n_train": len(tr), "n_val": len(va), "n_test": len(te)}
    ckpt, hist = train_model(ds.subset(tr), ds.subset(va), cfg, progress,
                             layout=int(ds.meta.get("layout", 1)), dataset_info=info)
    model = ckpt.build()
    for name, idx in (("val", va), ("test", te)):
        if len(idx):
            ckpt.metrics[name] = evaluate_model(model, ckpt.normalizer, ds.subset(idx), cfg.history, cfg.decay)
    return ckpt, hist


def main(argv: list[str] | None = None) -> int:
    from shared.runtime.config import add_config_arguments, settings_from_args

    ap = argparse.ArgumentParser(description="train the intent model")
    ap.add_argument("--data", type=Path, default=None, help="a dataset .npz (else --dataset is generated)")
    ap.add_argument("--dataset", default="large", help="generated dataset name: default (76) or large")
    ap.add_argument("--cache", type=Path, default=Path("var/intent"), help="cache of generated datasets")
    ap.add_argument("--out", type=Path, default=Path("var/intent/model.pt"))
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--no-progress", action="store_true")
    options = [f for f in TrainConfig.__dataclass_fields__ if f not in ("history", "decay")]  # from intent.*
    for f in options:
        default = TrainConfig.__dataclass_fields__[f].default
        ap.add_argument(f"--{f.replace('_', '-')}", dest=f"cfg_{f}", type=type(default), default=default)
    add_config_arguments(ap)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    settings = settings_from_args(args)
    cfg = TrainConfig(**{f: getattr(args, f"cfg_{f}") for f in options})
    cfg.history, cfg.decay = settings.intent.history, settings.intent.decay
    if args.data:
        ds = PlacementSet.load(args.data)
        info = {"name": str(args.data)}
    else:
        from studies.intent.dataset import load_or_generate
        ds = load_or_generate(args.dataset, settings=settings, cache_dir=args.cache, progress=not args.no_progress)
        info = {"name": args.dataset}
    if ds.shape != (settings.grid.n, settings.grid.m):
        raise SystemExit(f"dataset grid {ds.shape} != configured grid {(settings.grid.n, settings.grid.m)}")
    ckpt, _ = train_on(ds, cfg, progress=not args.no_progress, dataset_info=info)
    ckpt.save(args.out)
    te = ckpt.metrics.get("test", {}).get("p", {})
    print(f"wrote {args.out}: best epoch {ckpt.metrics['best_epoch']} of {ckpt.metrics['epochs_run']}, "
          f"val loss {ckpt.metrics['val_loss']:.4f}, {ckpt.metrics['train_s']:.1f} s")
    if te:
        print("test: " + ", ".join(f"{k} err {te[k]['mean_err_cells']:.2f} tol {te[k]['within_tol']:.0%}"
                                   for k in ("25%", "50%", "75%", "100%", "release")))
    return 0


if __name__ == "__main__":
    sys.exit(main())

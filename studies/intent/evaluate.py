"""Evaluation of intent models on test participants, and the ablation table.

Metrics, per trajectory at 25/50/75/100% of the reach (frame t0 + round(q (arrive - t0)), where t0
is the frame at which the hand starts moving and ``arrive`` the frame at which the cube touches the
table) and at the release frame (the hand lets go, after a short dwell on the table): the euclidean distance in cells between the argmax cell and the true cell, top-1
accuracy (argmax == true cell) and the rate within the planner's tolerance (|di| <= tol_x cells and
|dj| <= tol_y cells). Reported for the raw map p and the weighted map p_bar.

Command::

    python -m studies.intent.evaluate --checkpoint services/intent/checkpoints/default.pt \\
        --data var/intent/large.npz --ablations --doc docs/intent-evaluation.md

``--ablations`` trains, with the checkpoint's own training configuration and data split, the
gesture-only, gaze-only and causal-transformer variants and evaluates them on the same test
participants.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from services.intent.checkpoint import Checkpoint
from studies.intent.data import PlacementSet
from services.intent.model import FeatureNormalizer

POINTS = (0.25, 0.5, 0.75, 1.0)
POINT_NAMES = ("25%", "50%", "75%", "100%", "release")


def predict_maps(model: torch.nn.Module, norm: FeatureNormalizer, ds: PlacementSet,
                 batch: int = 64) -> list[np.ndarray]:
    """Whole-sequence inference: one float32[T, n, m] array of raw maps per trajectory."""
    model.eval()
    out: list[np.ndarray] = []
    lengths = ds.lengths
    for start in range(0, len(ds), batch):
        idx = range(start, min(len(ds), start + batch))
        L = int(max(lengths[p] for p in idx))
        x = np.zeros((len(idx), L, norm.input_size), np.float32)
        for r, p in enumerate(idx):
            sl = ds.frames(p)
            x[r, : lengths[p]] = norm.transform(ds.f[sl], ds.valid[sl])
        with torch.inference_mode():
            maps, _ = model(torch.from_numpy(x))
        out.extend(maps[r, : lengths[p]].numpy() for r, p in enumerate(idx))
    return out


def weighted_maps(maps: np.ndarray, history: int, decay: float) -> np.ndarray:
    """p_bar for every frame of one trajectory (the history starts empty at frame 0)."""
    T = len(maps)
    w = (1.0 - decay) ** np.arange(history)
    out = np.zeros_like(maps, dtype=np.float64)
    for i in range(history):
        out[i:] += w[i] * maps[: T - i]
    return (out / history).astype(np.float32)


def point_indices(T: int, t0: int, arrive: int, release: int) -> list[int]:
    """Frame indices of the evaluation points of one trajectory of T frames."""
    idx = [t0 + int(round(q * (arrive - t0))) for q in POINTS] + [release]
    return [int(min(max(k, 0), T - 1)) for k in idx]


def argmax_cells(maps: np.ndarray) -> np.ndarray:
    """int[T, 2] argmax cell of each map."""
    T, n, m = maps.shape
    flat = maps.reshape(T, -1).argmax(1)
    return np.stack([flat // m, flat % m], 1)


def score(maps: list[np.ndarray], ds: PlacementSet, tol_x: int = 1, tol_y: int = 2) -> dict[str, Any]:
    """Metrics at each evaluation point over the trajectories of ``ds``."""
    errs = np.zeros((len(ds), len(POINT_NAMES)))
    top1 = np.zeros_like(errs, dtype=bool)
    tol = np.zeros_like(errs, dtype=bool)
    for p, mp in enumerate(maps):
        cells = argmax_cells(mp)[point_indices(len(mp), int(ds.t0[p]), int(ds.arrive[p]), int(ds.release[p]))]
        d = np.abs(cells - ds.cell[p][None])
        errs[p] = np.hypot(d[:, 0], d[:, 1])
        top1[p] = (d == 0).all(1)
        tol[p] = (d[:, 0] <= tol_x) & (d[:, 1] <= tol_y)
    out: dict[str, Any] = {"n_trajectories": len(ds), "n_participants": int(len(np.unique(ds.participant)))}
    for k, name in enumerate(POINT_NAMES):
        out[name] = {"mean_err_cells": float(errs[:, k].mean()) if len(ds) else float("nan"),
                     "median_err_cells": float(np.median(errs[:, k])) if len(ds) else float("nan"),
                     "top1": float(top1[:, k].mean()) if len(ds) else float("nan"),
                     "within_tol": float(tol[:, k].mean()) if len(ds) else float("nan")}
    return out


def evaluate_model(model: torch.nn.Module, norm: FeatureNormalizer, ds: PlacementSet, history: int = 10,
                   decay: float = 0.1, tol_x: int = 1, tol_y: int = 2) -> dict[str, Any]:
    """{"p": metrics of the raw maps, "p_bar": metrics of the weighted maps}."""
    maps = predict_maps(model, norm, ds)
    return {"p": score(maps, ds, tol_x, tol_y),
            "p_bar": score([weighted_maps(mp, history, decay) for mp in maps], ds, tol_x, tol_y)}


# =============================================================================================
# report
# =============================================================================================
def markdown_tables(rows: list[tuple[str, dict[str, Any]]]) -> str:
    """Three markdown tables (mean euclidean error, top-1, within tolerance), one row per variant."""
    head = "| model | " + " | ".join(POINT_NAMES) + " |\n|---|" + "---:|" * len(POINT_NAMES) + "\n"
    parts = []
    for title, key, fmt in (("Mean euclidean error of the argmax cell (cells; lower is better)", "mean_err_cells", "{:.2f}"),
                            ("Top-1 cell accuracy", "top1", "{:.0%}"),
                            ("Within the planner's tolerance (|dx| <= 1 cell, |dy| <= 2 cells)", "within_tol", "{:.0%}")):
        body = "".join("| " + name + " | " + " | ".join(fmt.format(m[pt][key]) for pt in POINT_NAMES) + " |\n"
                       for name, m in rows)
        parts.append(f"**{title}**\n\n{head}{body}")
    return "\n".join(parts)


def _repo_path(path: Path) -> str:
    root = Path(__file__).resolve().parents[2]
    try:
        return str(Path(path).resolve().relative_to(root))
    except ValueError:
        return str(path)


def _load_data(args: argparse.Namespace, ckpt: Checkpoint) -> PlacementSet:
    if args.data:
        return PlacementSet.load(args.data)
    from studies.intent.dataset import load_or_generate
    from shared.runtime.config import Settings

    return load_or_generate(ckpt.dataset.get("name", "large"), Settings(grid=ckpt.grid), cache_dir=Path(args.cache),
                            progress=not args.no_progress)


def main(argv: list[str] | None = None) -> int:
    from studies.intent import train as train_mod

    ap = argparse.ArgumentParser(description="evaluate an intent checkpoint on test participants")
    ap.add_argument("--checkpoint", type=Path, default=None, help="default: the shipped default.pt")
    ap.add_argument("--data", type=Path, default=None, help="dataset .npz (default: the checkpoint's dataset)")
    ap.add_argument("--cache", default="var/intent", help="where generated datasets are cached")
    ap.add_argument("--split", choices=("test", "val", "train"), default="test")
    ap.add_argument("--ablations", action="store_true", help="also train and evaluate the ablations")
    ap.add_argument("--extra", action="append", default=[], metavar="FILE=LABEL",
                    help="also evaluate another checkpoint on the same test trajectories (repeatable)")
    ap.add_argument("--doc", type=Path, default=None, help="write the markdown report here")
    ap.add_argument("--json", type=Path, default=None, help="write the metrics as JSON here")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    from services.intent.checkpoint import DEFAULT_CHECKPOINT
    ckpt = Checkpoint.load(args.checkpoint or DEFAULT_CHECKPOINT)
    ds = _load_data(args, ckpt)
    split_seed = int(ckpt.train.get("split_seed", 0))
    parts = dict(zip(("train", "val", "test"), ds.split_by_participant(split_seed)))
    test = ds.subset(parts[args.split])
    h, eps = int(ckpt.train.get("history", 10)), float(ckpt.train.get("decay", 0.1))
    res = evaluate_model(ckpt.build(), ckpt.normalizer, test, h, eps)
    rows = [(f"{ckpt.arch.upper()}, all features (this checkpoint)", res["p"]), ("same, weighted p_bar", res["p_bar"])]
    results: dict[str, Any] = {"checkpoint": _repo_path(args.checkpoint or DEFAULT_CHECKPOINT),
                               "split": args.split, "main": res}
    for item in args.extra:
        path, _, label = item.partition("=")
        other = Checkpoint.load(path)
        r = evaluate_model(other.build(), other.normalizer, test, h, eps)
        r["label"] = label or path
        r["dataset"] = other.dataset
        results[f"extra:{label or path}"] = r
        rows.append((label or path, r["p"]))
    if args.ablations:
        base = train_mod.TrainConfig(**{k: v for k, v in ckpt.train.items() if k in train_mod.TrainConfig.__dataclass_fields__})
        for name, label, over in (("gesture", "GRU, gesture-only features", {"features": "gesture"}),
                                  ("gaze", "GRU, gaze-only features", {"features": "gaze"}),
                                  ("transformer", "causal transformer, all features", {"arch": "transformer"})):
            cfg = train_mod.TrainConfig(**{**base.__dict__, **over})
            t0 = time.perf_counter()
            ab, hist = train_mod.train_on(ds, cfg, progress=not args.no_progress)
            r = evaluate_model(ab.build(), ab.normalizer, test, h, eps)
            r["train_s"] = time.perf_counter() - t0
            r["epochs"] = len(hist["val"])
            r["label"] = label
            results[name] = r
            rows.append((label, r["p"]))
    table = markdown_tables(rows)
    print(table)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=1))
    if args.doc:
        write_doc(args.doc, ckpt, ds, test, table, results)
    return 0


NOTES = """## How to read it

- Each ablation is trained with the shipped checkpoint's configuration, seed and participant split,
  changing one thing: the input features (gesture = palm, elbow, shoulder and their velocities;
  gaze = head position, head normal, gaze-table point psi and their velocities) or the encoder
  (a 2-layer causal transformer in place of the GRU, same decoder).
- Extra rows (`--extra`) are other checkpoints evaluated on the same test trajectories; the
  76-trajectory model's participants (dataset seed 2022) are all different people from these.
- The data are simulated (services/robot_sim/person.py through perception's truth-mode sensing), not
  the paper's recordings; the figures say how well the model reads *our* simulated people. The
  paper's 2.025 cells is the error of its last predictive action in live trials, not one of these
  columns.
- `p_bar` (what the planner reads) lags `p` by design (h maps with decay eps, and 1/h
  normalisation), so it is a little worse at each point but steadier.
"""


def write_doc(path: Path, ckpt: Checkpoint, ds: PlacementSet, test: PlacementSet, table: str,
              results: dict[str, Any]) -> None:
    tr = ckpt.train
    lines = [
        "# Intent model: evaluation on test participants",
        "",
        "Written by `python -m studies.intent.evaluate` (services/intent/README.md gives the exact "
        "commands); do not edit by hand.",
        "",
        f"- checkpoint: `{results['checkpoint']}` ({ckpt.arch}, hidden {ckpt.model_kwargs.get('hidden')}, "
        f"grid {ckpt.shape[0]}x{ckpt.shape[1]}, label s_x={ckpt.label.get('s_x')}, s_y={ckpt.label.get('s_y')})",
        f"- dataset: `{ckpt.dataset.get('name', '?')}` ({len(ds)} trajectories, "
        f"{len(np.unique(ds.participant))} simulated participants, seed {ds.meta.get('seed', '?')}); "
        f"split by participant with seed {tr.get('split_seed', 0)}",
        f"- training: {ckpt.dataset.get('n_train', '?')} training / {ckpt.dataset.get('n_val', '?')} validation "
        f"trajectories, best epoch {ckpt.metrics.get('best_epoch')} of {ckpt.metrics.get('epochs_run')} "
        f"(early stopping, patience {tr.get('patience')}), {ckpt.metrics.get('train_s', 0):.0f} s on this machine's CPU",
        f"- test split: {len(test)} trajectories of {len(np.unique(test.participant))} participants never seen in training",
        f"- points: 25/50/75/100% of the reach (from the hand starting to move to the cube touching the table) "
        f"and the release frame (after the dwell on the table); "
        f"weighted p_bar with h={tr.get('history', 10)}, eps={tr.get('decay', 0.1)}",
        "",
        "## Results",
        "",
        table,
        "",
        "## Targets (issue 5, shipped checkpoint, raw p)",
        "",
        "| target | measured | met |",
        "|---|---:|:---:|",
    ]
    m = results["main"]["p"]
    for text, value, ok in (
            ("mean euclidean error at 50% <= 1.5 cells", f"{m['50%']['mean_err_cells']:.2f}", m["50%"]["mean_err_cells"] <= 1.5),
            ("mean euclidean error at release <= 0.5 cell", f"{m['release']['mean_err_cells']:.2f}", m["release"]["mean_err_cells"] <= 0.5),
            ("within tolerance at 75% >= 90%", f"{m['75%']['within_tol']:.0%}", m["75%"]["within_tol"] >= 0.9)):
        lines.append(f"| {text} | {value} | {'yes' if ok else 'NO'} |")
    lines += ["", "## Observations (computed from the tables above)", ""]
    for key, r in results.items():
        if not isinstance(r, dict) or "label" not in r:
            continue
        d50 = r["p"]["50%"]["mean_err_cells"] - m["50%"]["mean_err_cells"]
        drel = r["p"]["release"]["mean_err_cells"] - m["release"]["mean_err_cells"]
        extra = f"; trained in {r['train_s']:.0f} s ({r['epochs']} epochs)" if "train_s" in r else ""
        if "dataset" in r:
            extra += f"; trained on `{r['dataset'].get('name')}` ({r['dataset'].get('n_train')} training trajectories)"
        lines.append(f"- {r['label']}: mean error {d50:+.2f} cells at 50% and {drel:+.2f} at release against "
                     f"the shipped model{extra}.")
    lines += ["", NOTES]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines))


if __name__ == "__main__":
    sys.exit(main())

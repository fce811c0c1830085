"""Intent benchmark: per-frame inference time (CPU, batch 1, incremental) and training time.

- inference: the shipped checkpoint stepping frame by frame through recorded placements, timed for
  the model step alone and for the whole `IntentPredictor.step` (normalisation, model, weighted
  history, Heatmap message); the causal-transformer ablation (same size, untrained weights: the
  time does not depend on them) for comparison; torch on 1 thread (the service's setting);
- training: the shipped training configuration on the 76-trajectory ``default`` dataset (recording
  the dataset, then training with early stopping), wall time and epochs.

    python -m bench.intent [--frames 3000] [--skip-train]

Floor (issue 5): at most 1 ms per frame at p50.
"""
from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from bench.common import percentiles, print_table, write_results
from services.intent.checkpoint import DEFAULT_CHECKPOINT, Checkpoint
from studies.intent.dataset import DATASETS, generate
from services.intent.model import CausalTransformer
from services.intent.predictor import IntentPredictor
from studies.intent.train import TrainConfig, train_on
from shared.runtime.config import Settings
from shared.contract.messages import Features


def time_model_steps(model: torch.nn.Module, xs: np.ndarray, starts: set[int]) -> list[float]:
    out, state = [], None
    with torch.inference_mode():
        for k, x in enumerate(xs):
            if k in starts:
                state = None
            xt = torch.from_numpy(x)[None]
            t0 = time.perf_counter()
            _, state = model.step(xt, state)
            out.append(time.perf_counter() - t0)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=3000)
    ap.add_argument("--skip-train", action="store_true")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    ckpt = Checkpoint.load(DEFAULT_CHECKPOINT)
    t0 = time.perf_counter()
    ds = generate(DATASETS["default"], progress=False)
    record_s = time.perf_counter() - t0
    # enough placements, frame by frame, placement boundaries kept
    reps = int(np.ceil(args.frames / len(ds.f)))
    f = np.tile(ds.f, (reps, 1))[: args.frames]
    valid = np.tile(ds.valid, (reps, 1))[: args.frames]
    starts = {int(o) for o in ds.offsets[:-1]}
    xs = ckpt.normalizer.transform(f, valid)
    model = ckpt.build()
    time_model_steps(model, xs[:200], starts)  # warm-up
    gru = time_model_steps(model, xs, starts)

    pred = IntentPredictor(Settings(), ckpt)
    full, pid = [], 0
    for k in range(len(f)):
        if k % len(ds.f) in starts:
            pid += 1
        msg = Features(t=0.033 * k, f=f[k], valid=valid[k], placement_id=pid)
        t1 = time.perf_counter()
        pred.step(msg)
        full.append(time.perf_counter() - t1)

    tf = CausalTransformer(input_size=ckpt.normalizer.input_size, n=ckpt.shape[0], m=ckpt.shape[1],
                           hidden=ckpt.model_kwargs["hidden"]).eval()
    tf_times = time_model_steps(tf, xs[:1000], starts)

    rows = []
    results: dict = {"checkpoint": str(DEFAULT_CHECKPOINT), "torch_threads": 1, "floor_p50_ms": 1.0}
    for name, samples in (("GRU model.step (shipped)", gru), ("IntentPredictor.step (shipped, end to end)", full),
                          ("causal transformer step (ablation)", tf_times)):
        p = percentiles(samples, 1e3)
        results[name] = p
        rows.append([name, f"{p['p50']:.3f}", f"{p['p99']:.3f}", f"{p['mean']:.3f}", p["n"]])
    print_table(["per-frame inference, batch 1, CPU", "p50 ms", "p99 ms", "mean ms", "frames"], rows)
    results["record_default_s"] = record_s

    if not args.skip_train:
        cfg = TrainConfig(**{k: v for k, v in ckpt.train.items() if k in TrainConfig.__dataclass_fields__})
        t2 = time.perf_counter()
        trained, hist = train_on(ds, cfg, progress=False)
        train_s = time.perf_counter() - t2
        results["train_default"] = {"train_s": train_s, "epochs": len(hist["val"]),
                                    "best_epoch": trained.metrics["best_epoch"], "trajectories": len(ds),
                                    "s_per_epoch": train_s / len(hist["val"])}
        print()
        print_table(["training (76 trajectories, shipped config)", "value"],
                    [["record the dataset (s)", f"{record_s:.1f}"], ["train incl. early stopping (s)", f"{train_s:.1f}"],
                     ["epochs run / best", f"{len(hist['val'])} / {trained.metrics['best_epoch']}"],
                     ["s per epoch", f"{train_s / len(hist['val']):.2f}"]])
    p50 = results["IntentPredictor.step (shipped, end to end)"]["p50"]
    print(f"\nfloor: end-to-end p50 {p50:.3f} ms per frame {'<=' if p50 <= 1.0 else '>'} 1 ms")
    write_results("intent", results)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Intent benchmark: per-frame inference time (CPU, batch 1, incremental) and training time.

- inference: the shipped checkpoint stepping frame by frame through recorded sessions (rests and
  placements of simulated participants), timed for the model step alone and for the whole
  `IntentPredictor.step` (rest detection, body calibration, normalisation, model, weighted history,
  Heatmap message); the causal-transformer ablation (same size, untrained weights: the time does
  not depend on them) for comparison; torch on 1 thread (the service's setting);
- training: the shipped training configuration on a small recorded set (8 participants), wall
  time per epoch.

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
from studies.intent.sessions import SetSpec, generate
from services.intent.model import CausalTransformer
from services.intent.predictor import IntentPredictor
from studies.intent.train import TrainConfig, train_model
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
    ds = generate(SetSpec(participants=8, placements=4, seed=99), progress=False)
    record_s = time.perf_counter() - t0
    f, valid = ds.f[: args.frames], ds.valid[: args.frames]
    starts = {int(o) for o in ds.offsets[:-1]}  # a new person: the model starts afresh
    xs = ckpt.normalizer.transform(f, valid)
    model = ckpt.build()
    time_model_steps(model, xs[:200], starts)  # warm-up
    gru = time_model_steps(model, xs, starts)

    def end_to_end(settings: Settings) -> list[float]:
        out = []
        for k in range(len(f)):
            if k in starts:
                pred = IntentPredictor(settings, ckpt)
            msg = Features(t=float(ds.t[k]), f=f[k], valid=valid[k])
            t1 = time.perf_counter()
            pred.step(msg)
            out.append(time.perf_counter() - t1)
        return out

    full = end_to_end(Settings())
    # the planner's posterior trigger needs the per-cell posterior (an NNLS per map), measured beside it
    with_posterior = end_to_end(Settings(intent={"posterior": True}))

    tf = CausalTransformer(input_size=ckpt.normalizer.input_size, n=ckpt.shape[0], m=ckpt.shape[1],
                           hidden=ckpt.model_kwargs["hidden"]).eval()
    tf_times = time_model_steps(tf, xs[:1000], starts)

    rows = []
    results: dict = {"checkpoint": str(DEFAULT_CHECKPOINT), "torch_threads": 1, "floor_p50_ms": 1.0}
    for name, samples in (("GRU model.step (shipped)", gru), ("IntentPredictor.step (shipped, end to end)", full),
                          ("IntentPredictor.step with intent.posterior", with_posterior),
                          ("causal transformer step (ablation)", tf_times)):
        p = percentiles(samples, 1e3)
        results[name] = p
        rows.append([name, f"{p['p50']:.3f}", f"{p['p99']:.3f}", f"{p['mean']:.3f}", p["n"]])
    print_table(["per-frame inference, batch 1, CPU", "p50 ms", "p99 ms", "mean ms", "frames"], rows)
    results["record_s"] = record_s

    if not args.skip_train:
        cfg = TrainConfig(**{k: v for k, v in ckpt.train.items() if k in TrainConfig.__dataclass_fields__})
        cfg.epochs = 3
        t2 = time.perf_counter()
        trained, hist = train_model(ds, ds, cfg, progress=False)
        train_s = time.perf_counter() - t2
        results["train_small"] = {"train_s": train_s, "epochs": len(hist["val"]), "sessions": len(ds),
                                  "placements": len(ds.cell), "s_per_epoch": train_s / len(hist["val"])}
        print()
        print_table([f"training ({len(ds)} sessions, {len(ds.cell)} placements, shipped config)", "value"],
                    [["record the sessions (s)", f"{record_s:.1f}"], ["epochs", f"{len(hist['val'])}"],
                     ["s per epoch (incl. drawing the sequences)", f"{train_s / len(hist['val']):.2f}"]])
    p50 = results["IntentPredictor.step (shipped, end to end)"]["p50"]
    print(f"\nfloor: end-to-end p50 {p50:.3f} ms per frame {'<=' if p50 <= 1.0 else '>'} 1 ms")
    write_results("intent", results)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Scoring an intent checkpoint through the live predictor path (studies/intent/evaluate.py writes the report).

Every session of a set (studies/intent/sessions.py) is fed frame by frame to a fresh
`IntentPredictor`, the service's own core with its resets and its body calibration, exactly as the
service would receive the frames; nothing of the truth reaches it. From its heatmaps, per placement
(t0: the hand starts moving, arrive: the cube touches the table):

- the error of the argmax cell of ``p_bar`` (what the planner reads) at 25/50/75/100 % of the reach
  and at the release, in cells (euclidean), and whether it is within the planner's tolerance
  (|di| <= 1, |dj| <= 2 cells);
- the first trigger: the first frame, from the placement's request (when the simulated person is
  asked; a rest before it is counted below) to the release, whose trigger score passes gamma, as a fraction of the reach
  ((t - t0) / (arrive - t0): negative before the hand moves, none if it never passes), and whether
  its argmax cell is within tolerance;
- false triggers: the share of rest frames (outside every placement's request..done) whose score
  passes gamma, and the rest-only sessions (30 s of each rest style) with any frame that passes.

Trigger rules (whether a frame fires, given gamma): ``paper`` is the paper's p_hat = max p_bar > gamma;
``concentrated``: p_hat times the share of p_bar's mass inside the tolerance box around its argmax
> gamma (a spread-out map is not a confident one); ``posterior``: p_hat > gamma and the per-cell
posterior behind p_bar (services/intent/posterior.py) puts at least ``POSTERIOR_TARGET`` of its mass
within tolerance of the argmax (the goal is that likely to be right; the target is the share of
right triggers asked for, not fitted to any set).
"""
from __future__ import annotations

import sys
from dataclasses import dataclass
from typing import Any

import numpy as np

from services.intent.body import mirror_cells, mirror_frames
from services.intent.checkpoint import Checkpoint
from services.intent.posterior import CellPosterior
from services.intent.predictor import IntentPredictor
from shared.contract.messages import Features
from shared.runtime.config import Settings
from studies.intent.sessions import SessionSet

POINTS = (0.25, 0.5, 0.75, 1.0)
POINT_NAMES = ("25%", "50%", "75%", "100%", "release")
TOL = (1, 2)
POSTERIOR_TARGET = 0.9
#: rule -> (the frame quantities of a LiveRun, gamma) -> which frames fire
RULES: dict[str, Any] = {
    "paper": lambda q, gamma: q["p_hat"] > gamma,
    "concentrated": lambda q, gamma: q["p_hat"] * q["concentration"] > gamma,
    "posterior": lambda q, gamma: (q["p_hat"] > gamma) & (q["posterior"] >= POSTERIOR_TARGET),
}


@dataclass
class LiveRun:
    """One session through the predictor: per frame, the argmax cell of p_bar and what the rules read."""

    t: np.ndarray  # float64[T]
    cell: np.ndarray  # int64[T, 2]
    q: dict[str, np.ndarray]  # p_hat, concentration, posterior (mass within tolerance) -> float64[T]

    def fires(self, rule: str, gamma: float) -> np.ndarray:
        return RULES[rule](self.q, gamma)


def concentration(p_bar: np.ndarray, cell: tuple[int, int], tol: tuple[int, int] = TOL) -> float:
    """The share of p_bar's mass inside the tolerance box around ``cell``."""
    return CellPosterior.within(p_bar, cell, tol) / max(float(p_bar.sum()), 1e-9)


def settings_for(ckpt: Checkpoint) -> Settings:
    """Default settings on the grid the checkpoint was trained for."""
    return Settings(grid={k: ckpt.grid[k] for k in ("n", "m", "cell", "x0", "y_center", "table_z") if k in ckpt.grid})


def run_session(predictor: IntentPredictor, t: np.ndarray, f: np.ndarray, valid: np.ndarray, layout: int) -> LiveRun:
    posterior = CellPosterior.of(predictor.ckpt)
    cells, q = [], {"p_hat": [], "concentration": [], "posterior": []}
    for tk, fk, vk in zip(t, f, valid):
        hm = predictor.step(Features(t=float(tk), f=fk, valid=vk, layout=layout))
        cell = (int(hm.cell[0]), int(hm.cell[1]))
        cells.append(cell)
        q["p_hat"].append(hm.p_hat)
        q["concentration"].append(concentration(hm.p_bar, cell))
        q["posterior"].append(posterior.within(posterior(hm.p_bar)[0], cell, TOL))
    return LiveRun(np.asarray(t), np.array(cells, np.int64).reshape(-1, 2), {k: np.array(v) for k, v in q.items()})


def run_live(ckpt: Checkpoint, ds: SessionSet, settings: Settings | None = None, mirrored: bool = False,
             progress: bool = False, desc: str = "evaluate") -> list[LiveRun]:
    """Every session of ``ds`` through a fresh predictor (``mirrored``: its frames mirrored first)."""
    from tqdm import tqdm

    settings = settings or settings_for(ckpt)
    runs = []
    for s in tqdm(range(len(ds)), desc=desc, unit="session", disable=not progress, file=sys.stderr, leave=False):
        sl = ds.frames(s)
        f = mirror_frames(ds.f[sl], float(ds.grid["y_center"])) if mirrored else ds.f[sl]
        runs.append(run_session(IntentPredictor(settings, ckpt), ds.t[sl], f, ds.valid[sl], int(ckpt.layout)))
    return runs


def true_cells(ds: SessionSet, mirrored: bool = False) -> np.ndarray:
    return mirror_cells(ds.cell, ds.shape[1]) if mirrored else ds.cell


def within_tolerance(d: np.ndarray) -> np.ndarray:
    return (np.abs(d[..., 0]) <= TOL[0]) & (np.abs(d[..., 1]) <= TOL[1])


def score(runs: list[LiveRun], ds: SessionSet, gamma: float, rule: str = "paper", mirrored: bool = False) -> dict[str, Any]:
    """The metrics of the module docstring over every placement and rest frame of ``ds``."""
    cells = true_cells(ds, mirrored)
    errs, tols, trig, trig_ok, trig_err = [], [], [], [], []
    rest_frames = rest_hits = 0
    for s, run in enumerate(runs):
        t, fire = run.t, run.fires(rule, gamma)
        rest = np.ones(len(t), bool)
        for p in ds.placements(s):
            request, start, arrive, release, done = ds.times[p]
            rest &= ~((t >= request) & (t <= done))
            at = [start + q * (arrive - start) for q in POINTS] + [release]
            idx = np.minimum(np.searchsorted(t, at), len(t) - 1)
            d = run.cell[idx] - cells[p]
            errs.append(np.hypot(d[:, 0], d[:, 1]))
            tols.append(within_tolerance(d))
            window = np.flatnonzero((t >= request) & (t <= release) & fire)
            if len(window):
                k = window[0]
                trig.append((t[k] - start) / (arrive - start))
                trig_ok.append(bool(within_tolerance(run.cell[k] - cells[p])))
                trig_err.append(float(np.hypot(*(run.cell[k] - cells[p]))))
            else:
                trig.append(np.inf)
        rest_frames += int(rest.sum())
        rest_hits += int((rest & fire).sum())
    errs, tols, trig = np.array(errs), np.array(tols), np.array(trig)
    out: dict[str, Any] = {"placements": len(errs), "sessions": len(runs), "rest_frames": rest_frames}
    for k, name in enumerate(POINT_NAMES):
        out[name] = {"mean_err_cells": float(errs[:, k].mean()), "within_tol": float(tols[:, k].mean())}
    fired = np.isfinite(trig)
    out["trigger"] = {"gamma": gamma, "rule": rule, "median_fraction": float(np.median(trig)),
                      "triggered_before_release": float(fired.mean()),
                      "within_tol": float(np.mean(trig_ok)) if trig_ok else float("nan"),
                      "mean_err_cells": float(np.mean(trig_err)) if trig_err else float("nan"),
                      "before_hand_moved": float((trig < 0).mean())}
    out["rest_false_trigger_rate"] = rest_hits / max(rest_frames, 1)
    return out


def rest_triggers(runs: list[LiveRun], gamma: float, rule: str = "paper") -> dict[str, Any]:
    """Rest-only sessions: how many have any frame that fires, how many frames fire, the highest p_hat."""
    fired = [r.fires(rule, gamma) for r in runs]
    return {"sessions": len(runs), "with_trigger": int(sum(bool(f.any()) for f in fired)),
            "max_p_hat": float(max(float(r.q["p_hat"].max()) for r in runs)),
            "frames": int(sum(len(r.t) for r in runs)), "frames_above": int(sum(int(f.sum()) for f in fired))}


def curve(runs: list[LiveRun], ds: SessionSet, gammas: list[float], rule: str) -> list[dict[str, Any]]:
    """The trade-off of one rule: trigger time, trigger correctness and false triggers at each gamma."""
    rows = []
    for g in gammas:
        sc = score(runs, ds, g, rule)
        rows.append({**sc["trigger"], "rest_false_trigger_rate": sc["rest_false_trigger_rate"]})
    return rows

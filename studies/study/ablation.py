"""Ablations in one command: the same study under variants of one option, one row each in a table.

    handover study --ablation gamma --participants 4 --out var/ablation-gamma

`ABLATIONS` names the variants of each ablation (option overrides of the study's `StudyConfig`);
each variant is a whole study in ``OUT/<variant>/`` (its store rows, JSON file and report), and
``OUT/ablation.md`` (and ``ablation.json``) has one row per variant: the response and start-to-grab
gains, the utilisation share, the prediction error and the failed placements. Gesture-only and
gaze-only features need intent checkpoints trained on those features, which the project does not
ship: that ablation is refused with the reason rather than run on a model that never saw such input.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from studies.study.config import StudyConfig
from studies.study.trial import PLANNERS

ABLATIONS: dict[str, dict[str, dict[str, Any]]] = {
    "gamma": {f"gamma={g}": {"gamma": g} for g in (0.1, 0.3, 0.5, 0.7)},
    "history": {f"h={h},eps={e}": {"h": h, "eps": e} for h, e in ((1, 0.0), (5, 0.1), (10, 0.1), (20, 0.05))},
    "perception": {"truth": {"perception": "truth"}, "camera": {"perception": "camera"}},
    "planner": {p: {"planner": p} for p in PLANNERS},
}
UNAVAILABLE = {"features": "gesture-only and gaze-only features need intent checkpoints trained on those features "
                           "(python -m studies.intent.train); none is shipped"}


def variants(name: str, config: StudyConfig) -> dict[str, StudyConfig]:
    if name in UNAVAILABLE:
        raise ValueError(f"ablation {name!r} is not available: {UNAVAILABLE[name]}")
    if name not in ABLATIONS:
        raise ValueError(f"unknown ablation {name!r} (known: {', '.join(ABLATIONS)})")
    base = config.model_dump()
    return {label: StudyConfig(**{**base, **over}) for label, over in ABLATIONS[name].items()}


def _f(v: float | None, spec: str) -> str:
    return "-" if v is None else format(v, spec)


def run_ablation(name: str, config: StudyConfig, out_dir: Path | str, **run_kwargs: Any) -> list[dict[str, Any]]:
    """Run every variant (``run_kwargs`` go to `run_study`); writes ablation.md and .json; the rows."""
    from studies.study.runner import run_study

    out_dir = Path(out_dir)
    rows = []
    for label, variant in variants(name, config).items():
        summary = run_study(variant, out_dir / label.replace("=", "-").replace(",", "_"), **run_kwargs)
        a = summary["analysis"]
        rt, sg = a["overall"]["response_time"], a["overall"]["start_to_grab"]
        rows.append({"variant": label, "response_gain_s": rt["gain_s"], "response_gain_share": rt["gain_share"],
                     "start_to_grab_gain_s": sg["gain_s"], "start_to_grab_gain_share": sg["gain_share"],
                     "utilisation": a["utilisation"], "pred_err_cells": a["prediction_error"]["pred_err_cells"]["mean"],
                     "placements": a["placements"]["total"], "failed": a["placements"]["failed"],
                     "report": summary["report"]})
    lines = [f"# Ablation: {name}", "",
             f"{config.participants} participants x {config.trials} trials x {config.slots} slots per variant, "
             f"seed {config.seed}; each variant's report is in its folder.", "",
             "| variant | response gain | start-to-grab gain | utilisation | prediction error (cells) | failed |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        share = "-" if r["response_gain_share"] is None else f"{100 * r['response_gain_share']:.0f} %"
        share_sg = "-" if r["start_to_grab_gain_share"] is None else f"{100 * r['start_to_grab_gain_share']:.0f} %"
        util = "-" if r["utilisation"] is None else f"{100 * r['utilisation']:.0f} %"
        lines.append(f"| {r['variant']} | {_f(r['response_gain_s'], '.2f')} s ({share}) | "
                     f"{_f(r['start_to_grab_gain_s'], '.2f')} s ({share_sg}) | {util} | "
                     f"{_f(r['pred_err_cells'], '.2f')} | {r['failed']} of {r['placements']} |")
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "ablation.md").write_text("\n".join(lines) + "\n")
    (out_dir / "ablation.json").write_text(json.dumps({"ablation": name, "config": config.model_dump(mode="json"),
                                                       "rows": rows}, indent=1))
    return rows

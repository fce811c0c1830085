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


def _row(label: str, summary: dict[str, Any]) -> dict[str, Any]:
    a = summary["analysis"]
    rt, sg = a["overall"]["response_time"], a["overall"]["start_to_grab"]
    return {"variant": label, "response_gain_s": rt["gain_s"], "response_gain_share": rt["gain_share"],
            "start_to_grab_gain_s": sg["gain_s"], "start_to_grab_gain_share": sg["gain_share"],
            "utilisation": a["utilisation"], "pred_err_cells": a["prediction_error"]["pred_err_cells"]["mean"],
            "placements": a["placements"]["total"], "failed": a["placements"]["failed"],
            "report": summary["report"]}


def _pct(v: float | None) -> str:
    return "-" if v is None else f"{100 * v:.0f} %"


def write_table(name: str, config: dict[str, Any], rows: list[dict[str, Any]], out_dir: Path) -> None:
    lines = [f"# Ablation: {name}", "",
             f"{config['participants']} participants x {config['trials']} trials x {config['slots']} slots per "
             f"variant, seed {config['seed']}; each variant's report is in its folder.", "",
             "| variant | response gain | start-to-grab gain | utilisation | prediction error (cells) | failed |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['variant']} | {_f(r['response_gain_s'], '.2f')} s ({_pct(r['response_gain_share'])}) | "
                     f"{_f(r['start_to_grab_gain_s'], '.2f')} s ({_pct(r['start_to_grab_gain_share'])}) | "
                     f"{_pct(r['utilisation'])} | {_f(r['pred_err_cells'], '.2f')} | "
                     f"{r['failed']} of {r['placements']} |")
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "ablation.md").write_text("\n".join(lines) + "\n")
    (out_dir / "ablation.json").write_text(json.dumps({"ablation": name, "config": config, "rows": rows}, indent=1))


def run_ablation(name: str, config: StudyConfig, out_dir: Path | str, **run_kwargs: Any) -> list[dict[str, Any]]:
    """Run every variant (``run_kwargs`` go to `run_study`); writes ablation.md and .json; the rows."""
    from studies.study.runner import run_study

    out_dir = Path(out_dir)
    rows = [_row(label, run_study(variant, out_dir / label.replace("=", "-").replace(",", "_"), **run_kwargs))
            for label, variant in variants(name, config).items()]
    write_table(name, config.model_dump(mode="json"), rows, out_dir)
    return rows


def rewrite_ablation(out_dir: Path | str) -> Path:
    """Analyse every variant of ``out_dir/ablation.json`` again; rewrite their reports and the table."""
    from studies.study.runner import rewrite_report

    out_dir = Path(out_dir)
    data = json.loads((out_dir / "ablation.json").read_text())
    rows = []
    for row in data["rows"]:
        folder = Path(row["report"]).parent
        rewrite_report(folder)
        rows.append(_row(row["variant"], json.loads((folder / "study.json").read_text())))
    write_table(data["ablation"], data["config"], rows, out_dir)
    return out_dir / "ablation.md"

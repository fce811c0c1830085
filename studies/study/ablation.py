"""Ablations in one command: the same study under variants of one option, one row each in a table.

    handover study --ablation gamma --participants 4 --out var/ablation-gamma

`ABLATIONS` names the variants of each ablation (option overrides of the study's `StudyConfig`);
each variant is a whole study in ``OUT/<variant>/`` (its store rows, JSON file and report), and
``OUT/ablation.md`` (and ``ablation.json``) has one row per variant: the response and start-to-grab
gains, the utilisation share, the prediction error and the failed placements. The ``safety``
ablation (no SSM; SSM with the person's monitored speed at two floors; SSM at the constant v_h) is the efficiency-safety trade-off: its table adds the
minimum separation, the motion time lost to SSM, contacts and the share of the no-SSM start-to-grab
gain each variant keeps, and ``OUT/tradeoff.png`` plots the gains against them. The features
ablation swaps the intent model for the shipped ones trained on one cue only (gesture or gaze),
with the same recipe and core population as its "both cues" row (checkpoints/core_5x10.pt).
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from studies.study.config import STAGES, StudyConfig
from studies.study.trial import PLANNERS

ABLATIONS: dict[str, dict[str, dict[str, Any]]] = {
    "gamma": {f"gamma={g}": {"gamma": g} for g in (0.1, 0.3, 0.5, 0.7)},
    "history": {f"h={h},eps={e}": {"h": h, "eps": e} for h, e in ((1, 0.0), (5, 0.1), (10, 0.1), (20, 0.05))},
    "perception": {"truth": {"perception": "truth"}, "camera": {"perception": "camera"}},
    "planner": {p: {"planner": p} for p in PLANNERS},
    # no SSM; SSM with the person's monitored speed (floor 0.3 and 0.6 m/s); SSM at ISO 13855's constant
    "safety": {"off": {"safety": "off"},
               **{f"ssm,monitored,floor={f}": {"safety": "ssm", "v_h_mode": "monitored", "v_h_floor": f}
                  for f in (0.3, 0.6)},
               "ssm,v_h=1.6": {"safety": "ssm", "v_h_mode": "constant", "v_h": 1.6}},
    "features": {"both cues": {"features": "core"}, "gesture-only": {"features": "gesture"},
                 "gaze-only": {"features": "gaze"}},
    "stages": {st: {"stages": st} for st in STAGES},
    # the paper's trigger (p_hat > gamma) against the per-cell posterior's probability of the cell
    "trigger": {rule: {"trigger": rule} for rule in ("paper", "posterior")},
}


def variants(name: str, config: StudyConfig) -> dict[str, StudyConfig]:
    if name not in ABLATIONS:
        raise ValueError(f"unknown ablation {name!r} (known: {', '.join(ABLATIONS)})")
    base = config.model_dump()
    return {label: StudyConfig(**{**base, **over}) for label, over in ABLATIONS[name].items()}


def _folder(label: str) -> str:
    """A variant's folder name: its label with no '=', ',' or space."""
    return label.replace("=", "-").replace(",", "_").replace(" ", "-")


def _f(v: float | None, spec: str) -> str:
    return "-" if v is None else format(v, spec)


def _row(label: str, summary: dict[str, Any]) -> dict[str, Any]:
    a = summary["analysis"]
    rt, sg = a["overall"]["response_time"], a["overall"]["start_to_grab"]
    return {"variant": label, "response_gain_s": rt["gain_s"], "response_gain_share": rt["gain_share"],
            "start_to_grab_gain_s": sg["gain_s"], "start_to_grab_gain_share": sg["gain_share"],
            "utilisation": a["utilisation"], "pred_err_cells": a["prediction_error"]["pred_err_cells"]["mean"],
            "placements": a["placements"]["total"], "failed": a["placements"]["failed"],
            "report": summary["report"], **_idle_row(Path(summary["report"]).parent / "study.json"),
            **_safety_row(a.get("safety") or {})}


def _idle_row(study_json: Path) -> dict[str, Any]:
    """Median idle time (release -> grasp) per mode of a variant's done placements."""
    rows = json.loads(study_json.read_text())["placements"] if study_json.is_file() else []
    out = {}
    for mode in ("preemptive", "reactive"):
        vals = [r["idle_time"] for r in rows if r.get("mode") == mode and r.get("status") == "done"
                and r.get("idle_time") is not None]
        out[f"idle_{mode}_median_s"] = float(np.median(vals)) if vals else None
    return out


def _safety_row(s: dict[str, Any]) -> dict[str, Any]:
    """Both modes together: the smallest true separation, the mean motion time lost to SSM, contacts."""
    modes = [s[m] for m in ("reactive", "preemptive") if m in s]
    sep = [m["min_sep_truth_m"]["min"] for m in modes if m.get("min_sep_truth_m")]
    slowed = {k: s[k]["time_slowed_s"]["mean"] for k in ("reactive", "preemptive")
              if k in s and s[k].get("time_slowed_s")}
    moving = [m["min_sep_moving_truth_m"] for m in modes if m.get("min_sep_moving_truth_m") is not None]
    return {"min_sep_truth_m": min(sep) if sep else None, "time_slowed_s": slowed,
            "min_sep_moving_truth_m": min(moving) if moving else None,
            "below_static_moving": sum(m.get("below_static_moving") or 0 for m in modes),
            "timeouts": sum(m["outcomes"].get("timeout", 0) for m in modes),
            "contacts": sum(m["contact_placements"] for m in modes),
            "below_static": sum(m["below_static"] or 0 for m in modes), "static_m": s.get("static_m")}


def _pct(v: float | None) -> str:
    return "-" if v is None else f"{100 * v:.0f} %"


def write_table(name: str, config: dict[str, Any], rows: list[dict[str, Any]], out_dir: Path) -> None:
    lines = [f"# Ablation: {name}", "",
             f"{config['participants']} participants x {config['trials']} trials x {config['slots']} slots per "
             f"variant, seed {config['seed']}; each variant's report is in its folder.", "",
             "| variant | response gain | start-to-grab gain | utilisation | prediction error (cells) | "
             "idle time median P / R | failed |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['variant']} | {_f(r['response_gain_s'], '.2f')} s ({_pct(r['response_gain_share'])}) | "
                     f"{_f(r['start_to_grab_gain_s'], '.2f')} s ({_pct(r['start_to_grab_gain_share'])}) | "
                     f"{_pct(r['utilisation'])} | {_f(r['pred_err_cells'], '.2f')} | "
                     f"{_f(r.get('idle_preemptive_median_s'), '.2f')} / {_f(r.get('idle_reactive_median_s'), '.2f')} s | "
                     f"{r['failed']} of {r['placements']} |")
    if name == "safety":
        lines += safety_tradeoff(rows, out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "ablation.md").write_text("\n".join(lines) + "\n")
    (out_dir / "ablation.json").write_text(json.dumps({"ablation": name, "config": config, "rows": rows}, indent=1))


def safety_tradeoff(rows: list[dict[str, Any]], out_dir: Path) -> list[str]:
    """The efficiency-safety table (Markdown lines) and ``tradeoff.png``: each variant's gains against its
    minimum separation and the time SSM slowed the arm, and the share of the no-SSM gain it keeps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    base = next((r["start_to_grab_gain_s"] for r in rows if r["variant"] == "off"), None)
    lines = ["", "## Efficiency and safety", "",
             "| variant | response gain | start-to-grab gain | kept of the no-SSM start-to-grab gain | "
             "min separation (true) | placements below C + Z_d + Z_r | the same while the arm moves | "
             "motion time lost, R / P (mean) | contacts | timeouts |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    if any("kept_same_pairs" in r for r in rows):
        lines[-2] += " kept on the pairs it finished (pairs) | the same, of the median pair's gain |"
        lines[-1] += "---|---|"
    for r in rows:
        kept = r["start_to_grab_gain_s"] / base if base and r["start_to_grab_gain_s"] is not None else None
        slowed = r.get("time_slowed_s") or {}
        lines.append(f"| {r['variant']} | {_f(r['response_gain_s'], '.2f')} s | {_f(r['start_to_grab_gain_s'], '.3f')} s | "
                     f"{_pct(kept)} | {_f(r.get('min_sep_truth_m'), '.3f')} m | {r.get('below_static', '-')} "
                     f"(at {_f(r.get('static_m'), '.2f')} m) | {_f(r.get('min_sep_moving_truth_m'), '.3f')} m, "
                     f"{r.get('below_static_moving', '-')} | {_f(slowed.get('reactive'), '.2f')} / "
                     f"{_f(slowed.get('preemptive'), '.2f')} s | {r.get('contacts', '-')} | {r.get('timeouts', '-')} |"
                     + (f" {_pct(r.get('kept_same_pairs'))} ({r.get('same_pairs', 0)}) |"
                        f" {_pct(r.get('kept_median_same_pairs'))} |"
                        if any("kept_same_pairs" in x for x in rows) else ""))
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
    for r in rows:
        slowed = r.get("time_slowed_s") or {}
        x = [r.get("min_sep_truth_m"), slowed.get("preemptive")]
        for ax, xv in zip(axes, x):
            for key, marker in (("response_gain_s", "o"), ("start_to_grab_gain_s", "s")):
                if xv is not None and r[key] is not None:
                    ax.plot(xv, r[key], marker, color="tab:blue" if key == "response_gain_s" else "tab:orange")
                    ax.annotate(r["variant"], (xv, r[key]), fontsize=7, xytext=(3, 3), textcoords="offset points")
    axes[0].set_xlabel("smallest true separation over the study (m)")
    axes[1].set_xlabel("motion time lost to SSM per preemptive placement (s)")
    for ax in axes:
        ax.set_ylabel("gain over reactive (s)")
    fig.suptitle("preemptive gain over reactive: response (blue circles), start-to-grab (orange squares)", fontsize=9)
    fig.tight_layout()
    out_dir.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_dir / "tradeoff.png", dpi=110)
    plt.close(fig)
    if any("kept_same_pairs" in r for r in rows):
        lines += ["", "Kept: the variant's start-to-grab gain (the mean over its pairs) over the no-SSM one; on the "
                  "pairs both finished; and the median pair's gain over the no-SSM median pair's on those pairs "
                  "(a few pairs held for tens of seconds do not set it)."]
    lines += ["", "![gains against separation and slow-down](tradeoff.png)", ""]
    return lines


def run_ablation(name: str, config: StudyConfig, out_dir: Path | str, **run_kwargs: Any) -> list[dict[str, Any]]:
    """Run every variant (``run_kwargs`` go to `run_study`); writes ablation.md and .json; the rows."""
    from studies.study.runner import run_study

    out_dir = Path(out_dir)
    rows = [_row(label, run_study(variant, out_dir / _folder(label), **run_kwargs))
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


def assemble(name: str, studies: dict[str, Path | str], out_dir: Path | str, participants: int | None = None,
             trials: int | None = None) -> Path:
    """An ablation's table from studies run separately on the same seeds (each ``study.json``), each cut
    to its first ``participants`` and ``trials`` (a study's trial seeds depend on (seed, participant,
    trial) alone, so a larger study holds a smaller one's placements); every variant's report is
    rewritten in ``out_dir/<variant>/``. Returns the table's path."""
    from studies.study.analysis import analyse
    from studies.study.report import write_report

    out_dir, rows, config, base_pairs = Path(out_dir), [], None, None
    for label, folder in studies.items():
        data = json.loads((Path(folder) / "study.json").read_text())
        keep = [r for r in data["placements"] if (participants is None or r["participant"] < participants)
                and (trials is None or r["trial"] < trials)]
        config = {**data["config"], "participants": participants or data["config"]["participants"],
                  "trials": trials or data["config"]["trials"]}
        analysis = analyse(keep, data["run"].get("safety", {}).get("static_m"))
        report = write_report(keep, analysis, config, out_dir / _folder(label), {**data["run"], "source": str(folder)})
        row = _row(label, {"analysis": analysis, "report": str(report)})
        gains = _pair_gains(keep)
        base_pairs = gains if base_pairs is None else base_pairs
        shared = [k for k in gains if k in base_pairs]
        if shared and sum(base_pairs[k] for k in shared):
            # the share kept on the very pairs this variant finished (its timeouts left out of both)
            row["kept_same_pairs"] = sum(gains[k] for k in shared) / sum(base_pairs[k] for k in shared)
            row["same_pairs"] = len(shared)
            # the same with medians: a few pairs held tens of seconds (SSM's far-row cells) do not set it
            base_median = float(np.median([base_pairs[k] for k in shared]))
            if base_median:
                row["kept_median_same_pairs"] = float(np.median([gains[k] for k in shared])) / base_median
        rows.append(row)
    write_table(name, config, rows, out_dir)
    return out_dir / "ablation.md"


def _pair_gains(rows: list[dict[str, Any]]) -> dict[tuple, float]:
    """The start-to-grab gain (reactive - preemptive) of each pair both done, by (participant, pair, slot)."""
    from studies.study.analysis import pairs

    return {(r["participant"], r["trial"] // 2, r["idx"]): r["start_to_grab"] - p["start_to_grab"]
            for r, p in pairs(rows) if r.get("start_to_grab") is not None and p.get("start_to_grab") is not None}


def main(argv: list[str] | None = None) -> None:
    """``python -m studies.study.ablation NAME OUT LABEL=STUDY_DIR ... [--participants P] [--trials T]``."""
    import argparse

    ap = argparse.ArgumentParser(description=assemble.__doc__.split(";")[0])
    ap.add_argument("name")
    ap.add_argument("out", type=Path)
    ap.add_argument("studies", nargs="+", help="LABEL=STUDY_DIR, the first label the baseline ('off')")
    ap.add_argument("--participants", type=int, default=None)
    ap.add_argument("--trials", type=int, default=None)
    args = ap.parse_args(argv)
    studies = dict(s.rsplit("=", 1) for s in args.studies)
    print(assemble(args.name, studies, args.out, args.participants, args.trials).read_text())


if __name__ == "__main__":
    main()

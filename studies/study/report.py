"""The study's report folder: Markdown and PNG figures (matplotlib, Agg backend), from `analyse`'s numbers.

`write_report(rows, analysis, config, out_dir, meta)` writes into ``out_dir``:
- ``fig5_times.png``: the paper's Fig. 5 analogue, per-slot boxplots of response (top) and
  start-to-grab time (bottom), R(eactive) and P(reemptive), median line and mean dot;
- ``fig6_errors.png``: the Fig. 6 analogue, prediction errors at the last predictive action in
  x-grids, y-grids, euclidean grids and metres (the metres panel with every sample, jittered);
- ``min_distance.png``: the distribution of each placement's minimum human-robot distance;
- ``safety.png``: the distribution of each placement's minimum separation from the person's true
  skeleton (robot_sim's safety record), with S_p's static part C + Z_d + Z_r;
- ``report.md``: the headline table beside the paper's numbers, the goals, the per-slot table (means,
  medians, paired Wilcoxon p), the release -> grasp breakdown per mode, prediction errors, distances
  and how the study was run (with the speed preset).
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from services.control.metrics import BREAKDOWN, BREAKDOWN_LABELS  # noqa: E402

FIGURES = ("fig5_times.png", "fig6_errors.png", "min_distance.png", "safety.png")
_LABELS = {"response_time": "response time (s)", "start_to_grab": "start-to-grab time (s)"}


def _fmt(v: Any, spec: str = ".3f") -> str:
    return "-" if v is None else format(v, spec)


def _p(v: float | None) -> str:
    return "-" if v is None else (f"{v:.1e}" if v < 1e-3 else f"{v:.3f}")


def _pct(v: float | None) -> str:
    return "-" if v is None else f"{100 * v:.1f} %"


def figure_times(rows: list[dict[str, Any]], slots: list[dict[str, Any]], path: Path) -> None:
    n = max(1, len(slots))
    fig, axes = plt.subplots(2, n, figsize=(1.3 * n + 1.5, 5.5), sharey="row", squeeze=False)
    done = [r for r in rows if r["status"] == "done"]
    for row, metric in enumerate(("response_time", "start_to_grab")):
        for col, s in enumerate(slots):
            ax = axes[row][col]
            data = [[r[metric] for r in done if r["idx"] == s["idx"] and r["mode"] == mode
                     and r.get(metric) is not None] for mode in ("reactive", "preemptive")]
            ax.boxplot([d or [np.nan] for d in data], tick_labels=["R", "P"], widths=0.6,
                       medianprops={"color": "goldenrod"})
            ax.plot([1, 2], [np.mean(d) if d else np.nan for d in data], "o", color="tab:blue", ms=4)
            if row == 0:
                ax.set_title(f"{s['slot'][0]},{s['slot'][1]}", fontsize=9)
            if col == 0:
                ax.set_ylabel(_LABELS[metric])
            ax.tick_params(labelsize=8)
    fig.suptitle("per slot (cell i,j): reactive (R) vs preemptive (P); line median, dot mean")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def figure_errors(rows: list[dict[str, Any]], path: Path) -> None:
    pre = [r for r in rows if r["status"] == "done" and r["mode"] == "preemptive" and r.get("pred_err_cells") is not None]
    panels = (("pred_dx_cells", "x-grids"), ("pred_dy_cells", "y-grids"), ("pred_err_cells", "euclidean grids"),
              ("pred_err_m", "metres"))
    fig, axes = plt.subplots(1, 4, figsize=(10, 3.6))
    rng = np.random.default_rng(0)
    for ax, (key, label) in zip(axes, panels):
        vals = [r[key] for r in pre if r.get(key) is not None]
        ax.boxplot([vals or [np.nan]], tick_labels=[label], widths=0.5, medianprops={"color": "goldenrod"})
        if not vals:
            continue
        ax.plot([1], [np.mean(vals)], "o", color="tab:blue", ms=4)
        if key == "pred_err_m":
            ax.plot(1 + rng.normal(0, 0.05, len(vals)), vals, ".", color="gray", alpha=0.4, ms=3)
    axes[0].set_ylabel("error of the last predictive goal")
    fig.suptitle(f"prediction error at the last predictive action before the definitive one (n = {len(pre)})")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _histogram_by_mode(rows: list[dict[str, Any]], key: str, xlabel: str, path: Path,
                       line: tuple[float, str] | None = None) -> None:
    """Each mode's distribution of ``key`` over the placements done (and a labelled vertical line)."""
    fig, ax = plt.subplots(figsize=(6, 3.6))
    for mode, color in (("reactive", "tab:orange"), ("preemptive", "tab:blue")):
        d = [r[key] for r in rows if r["status"] == "done" and r["mode"] == mode and r.get(key) is not None]
        if d:
            ax.hist(d, bins=30, alpha=0.55, color=color, label=f"{mode} (n = {len(d)})")
    if line is not None:
        ax.axvline(line[0], color="black", ls="--", lw=1, label=line[1])
    ax.set_xlabel(xlabel)
    ax.set_ylabel("placements")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def figure_distance(rows: list[dict[str, Any]], path: Path) -> None:
    _histogram_by_mode(rows, "min_distance_m", "minimum human-robot distance during a placement (m)", path)


def figure_safety(rows: list[dict[str, Any]], static_m: float | None, path: Path) -> None:
    line = None if static_m is None else (static_m, f"C + Z_d + Z_r = {static_m:.2f} m")
    _histogram_by_mode(rows, "min_sep_truth_m", "minimum separation from the true skeleton during a placement (m)",
                       path, line)


def safety_lines(s: dict[str, Any]) -> list[str]:
    """The safety section's tables (Markdown lines) from `analysis.safety`."""
    from services.control.metrics import OUTCOMES

    modes = ("reactive", "preemptive")
    lines = ["| | " + " | ".join(modes) + " |", "|---|---|---|"]
    lines += [f"| outcome: {o} | " + " | ".join(str(s[m]["outcomes"][o]) for m in modes) + " |" for o in OUTCOMES]

    def cell(m: str, key: str, sub: str | None = None, spec: str = ".3f") -> str:
        v = s[m].get(key)
        return _fmt(v if sub is None or v is None else v[sub], spec)

    lines += [
        "| placements with contact | " + " | ".join(str(s[m]["contact_placements"]) for m in modes) + " |",
        "| min separation, true (min / 5th pct / median, m) | " + " | ".join(
            f"{cell(m, 'min_sep_truth_m', 'min')} / {cell(m, 'min_sep_truth_m', 'p5')} / "
            f"{cell(m, 'min_sep_truth_m', 'median')}" for m in modes) + " |",
        "| min separation, true, while the arm moves (min, m) | " + " | ".join(
            cell(m, "min_sep_moving_truth_m") for m in modes) + " |",
        "| placements below C + Z_d + Z_r while the arm moves | "
        + " | ".join(_fmt(s[m].get("below_static_moving"), "d") for m in modes) + " |",
        "| min separation, as perceived (min, m) | " + " | ".join(cell(m, "min_sep_perceived_m") for m in modes) + " |",
        f"| placements below C + Z_d + Z_r ({_fmt(s.get('static_m'), '.3f')} m) | "
        + " | ".join(_fmt(s[m]["below_static"], "d") for m in modes) + " |",
        "| time below S_p (mean / max, s) | " + " | ".join(
            f"{cell(m, 'time_below_sp_s', 'mean', '.2f')} / {cell(m, 'time_below_sp_s', 'max', '.2f')}" for m in modes) + " |",
        "| time in protective stop (mean / max, s) | " + " | ".join(
            f"{cell(m, 'time_stopped_s', 'mean', '.2f')} / {cell(m, 'time_stopped_s', 'max', '.2f')}" for m in modes) + " |",
        "| motion time lost to SSM (mean / max, s) | " + " | ".join(
            f"{cell(m, 'time_slowed_s', 'mean', '.2f')} / {cell(m, 'time_slowed_s', 'max', '.2f')}" for m in modes) + " |",
        "| peak robot speed within 0.5 m (mean / max, m/s) | " + " | ".join(
            f"{cell(m, 'peak_speed_near_mps', 'mean', '.2f')} / {cell(m, 'peak_speed_near_mps', 'max', '.2f')}"
            for m in modes) + " |",
    ]
    return lines


def headline_table(a: dict[str, Any]) -> list[str]:
    """The headline table (Markdown lines): ours beside the paper's."""
    o, paper = a["overall"], a["paper"]
    rt, sg = o["response_time"], o["start_to_grab"]
    err = a["prediction_error"]
    return [
        "| | this study | paper |",
        "|---|---|---|",
        f"| reactive response time, mean | {_fmt(rt['reactive']['mean'], '.2f')} s | not reported |",
        f"| preemptive response time, mean | {_fmt(rt['preemptive']['mean'], '.2f')} s | not reported |",
        f"| response-time gain (paired mean) | {_fmt(rt['gain_s'], '.2f')} s ({_pct(rt['gain_share'])}) "
        f"| {paper['response_gain_s']} s |",
        f"| reactive start-to-grab, mean | {_fmt(sg['reactive']['mean'], '.2f')} s | not reported |",
        f"| start-to-grab gain (paired mean) | {_fmt(sg['gain_s'], '.3f')} s ({_pct(sg['gain_share'])}) "
        f"| {paper['start_to_grab_gain_s']} s |",
        f"| utilisation (start-to-grab gain / response gain) | {_pct(a['utilisation'])} "
        f"| {100 * paper['utilisation']:.0f} % |",
        f"| prediction error, last predictive action | {_fmt(err['pred_err_cells']['mean'], '.3f')} cells, "
        f"{_fmt(err['pred_err_m']['mean'], '.3f')} m | {paper['pred_err_cells']} cells |",
        f"| slot tests with p < 0.0001 and a gain (both times) | {a['slots_significant_paper']} of "
        f"{a['slot_tests']} | 22 of 22 |",
    ]


def breakdown_table(rows: list[dict[str, Any]]) -> list[str]:
    """The release -> grasp breakdown (Markdown lines): mean and median of each row per mode, over
    the done placements that have it (services/control/metrics.py `breakdown`)."""
    lines = ["| from release to grasp | reactive mean / median | preemptive mean / median |", "|---|---|---|"]
    have = {mode: [r for r in rows if r["status"] == "done" and r["mode"] == mode and r.get(BREAKDOWN[0]) is not None]
            for mode in ("reactive", "preemptive")}

    def cell(mode: str, key: str) -> str:
        vals = [r[key] for r in have[mode] if r.get(key) is not None]
        return f"{_fmt(float(np.mean(vals)) if vals else None)} / {_fmt(float(np.median(vals)) if vals else None)}"

    lines += [f"| {BREAKDOWN_LABELS[k]} | {cell('reactive', k)} | {cell('preemptive', k)} |" for k in BREAKDOWN]
    lines.append(f"| **idle time (release -> grasp)** | {cell('reactive', 'idle_time')} | {cell('preemptive', 'idle_time')} |")
    lines += ["", f"Placements with a breakdown: {len(have['reactive'])} reactive, {len(have['preemptive'])} "
              "preemptive; seconds; the rows add up to the idle time."]
    return lines


def _trigger(trigger: dict | None) -> str:
    """The run's predictive trigger in words (planner.trigger)."""
    if not trigger:
        return "not recorded"
    rule = f"p_hat > {trigger['gamma']}"
    if trigger["rule"] == "posterior":
        rule += f" and a posterior of at least {trigger['posterior_target']} within tolerance (`posterior`)"
    else:
        rule += " (`paper`)"
    return rule


def write_report(rows: list[dict[str, Any]], a: dict[str, Any], config: dict[str, Any], out_dir: Path,
                 meta: dict[str, Any]) -> Path:
    """Figures and report.md in ``out_dir``; returns the Markdown's path."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    figure_times(rows, a["per_slot"], out_dir / FIGURES[0])
    figure_errors(rows, out_dir / FIGURES[1])
    figure_distance(rows, out_dir / FIGURES[2])
    safety = a.get("safety") or {}
    figure_safety(rows, safety.get("static_m"), out_dir / FIGURES[3])
    pl, err, dist = a["placements"], a["prediction_error"], a["min_distance_m"]
    lines = [
        "# Case study: preemptive vs reactive on held-out simulated participants", "",
        f"{config['participants']} participants x {config['trials']} trials x {config['slots']} slots "
        f"({pl['total']} placements, {pl['done']} done, {pl['failed']} failed; {pl['pairs']} reactive/preemptive "
        f"pairs), perception `{config['perception']}`, planner `{config['planner']}`, seed {config['seed']}, "
        f"participant seeds {config['participant_seed_base']}..{config['participant_seed_base'] + config['participants'] - 1} "
        "(none in the intent training sets).", "",
        f"Run: engine `{meta.get('engine')}`, {meta.get('workers')} workers, {_fmt(meta.get('wall_s'), '.1f')} s wall, "
        f"intent checkpoint `{meta.get('checkpoint')}` (sha256 {str(meta.get('checkpoint_sha256'))[:12]}); compute charged to sim time as fixed latencies "
        f"(intent {meta.get('intent_charge_s')} s per heatmap, perception {meta.get('perception_charge_s')} s per "
        f"frame, planner {meta.get('planner_charge_s')} s per trajectory); speed preset "
        f"`{meta.get('motion_preset', 'not recorded')}` (shared/workcell/arm.py PRESETS); predictive trigger "
        f"{_trigger(meta.get('trigger'))}.", "",
        "## Headline", "", *headline_table(a), "",
        "## Goals (issue 13; goals, not floors)", "",
        "| goal | target | reached | met |", "|---|---|---|---|",
        *[f"| {g['goal']} | {g['target']} | {_fmt(g['value'], '.3f')} | {'-' if g['met'] is None else ('yes' if g['met'] else 'no')} |"
          for g in a["goals"]], "",
        f"Preemptive beats reactive on every slot at p < 0.0001 (both times): "
        f"**{'yes' if a['beats_reactive_on_every_slot'] else 'no'}**; at p < 0.05 with a gain: "
        f"{a['slots_significant_p05']} of {a['slot_tests']} slot tests.", "",
        "## Per slot (Fig. 5 analogue)", "", "![response and start-to-grab time per slot](fig5_times.png)", "",
        "| slot | pairs | response R mean / median | response P mean / median | gain | p | "
        "start-to-grab R mean / median | start-to-grab P mean / median | gain | p |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for s in a["per_slot"]:
        cells = [f"{s['slot'][0]},{s['slot'][1]}", str(s["response_time"]["n_pairs"])]
        for m in ("response_time", "start_to_grab"):
            b = s[m]
            cells += [f"{_fmt(b['reactive']['mean'], '.2f')} / {_fmt(b['reactive']['median'], '.2f')}",
                      f"{_fmt(b['preemptive']['mean'], '.2f')} / {_fmt(b['preemptive']['median'], '.2f')}",
                      _fmt(b["gain_s"], ".2f"), _p(b["wilcoxon_p"])]
        lines.append("| " + " | ".join(cells) + " |")
    lines += [
        "", "Times in seconds; R reactive, P preemptive; gain = paired mean of R - P; p: paired Wilcoxon "
        "signed-rank, two-sided (scipy.stats.wilcoxon).", "",
        "## Release -> grasp breakdown", "",
        f"Definitive motions `{meta.get('stages', 'sequential')}` (sequential: the paper's, each to rest; blended: "
        f"`planner.blend_stages`), gripper close {_fmt(meta.get('grasp_close_s'))} s "
        f"({'pre-shaped' if meta.get('gripper_preshape') else 'from the whole opening'}: `planner.gripper_preshape`; "
        f"sent {_fmt(meta.get('close_lead_s') or 0.0)} s before the descent ends: `planner.close_on_arrival`), "
        "both modes.", "",
        *breakdown_table(rows), "",
        "## Prediction error (Fig. 6 analogue)", "", "![prediction errors](fig6_errors.png)", "",
        "| | mean | median |", "|---|---|---|",
        *[f"| {label} | {_fmt(err[k]['mean'])} | {_fmt(err[k]['median'])} |" for k, label in
          (("pred_dx_cells", "x-grids"), ("pred_dy_cells", "y-grids"), ("pred_err_cells", "euclidean grids"),
           ("pred_err_m", "metres"))], "",
        f"Of the preemptive placements, {_pct(err['share_with_prediction'])} had a predictive action before the "
        f"definitive one; of those, {_pct(err['exact_cell_share'])} aimed at the right cell.", "",
        "## Minimum human-robot distance", "", "![minimum distance](min_distance.png)", "",
        "| mode | placements | min | 5th percentile | median |", "|---|---|---|---|---|",
        *[f"| {mode} | {d.get('n', 0)} | {_fmt(d.get('min'))} m | {_fmt(d.get('p5'))} m | {_fmt(d.get('median'))} m |"
          for mode, d in dist.items()], "",
    ]
    if safety:
        run_safety = meta.get("safety") or {}
        lines += [
            "## Safety (docs/safety.md)", "",
            f"Speed and separation monitoring: `{config.get('safety', 'off')}` (v_h {run_safety.get('v_h')} m/s, "
            f"{run_safety.get('v_h_mode', 'constant')}; "
            "off: the layer only records). Outcomes as HandoverSim counts them (every placement); the "
            "separations are from the arm's collision spheres to the person's skeleton (true: the "
            "simulator's; perceived: perception's keypoints, what SSM acts on).", "",
            *safety_lines(safety), "", "![minimum separation](safety.png)", "",
        ]
    notes = a.get("notes", {})
    contact = notes.get("contact_placements", {})
    lines += [
        "## Notes", "",
        f"- {notes.get('preemptive_left_before_hand_start', 0)} of {notes.get('preemptive_placements', 0)} "
        "preemptive placements have a negative response time: the planner left ready on a prediction made "
        "before the hand started moving (the metric counts that as gain).",
        f"- Placements with contact (a contact event or a negative minimum human-robot distance, of every "
        f"placement): {contact.get('reactive', 0)} "
        f"reactive, {contact.get('preemptive', 0)} preemptive.", "",
    ]
    failures = sorted({r["reason"] for r in rows if r["status"] != "done" and r.get("reason")})
    if failures:
        lines += ["## Failed placements", "", *[f"- {f}" for f in failures], ""]
    path = out_dir / "report.md"
    path.write_text("\n".join(lines))
    return path

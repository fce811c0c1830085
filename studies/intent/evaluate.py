"""Evaluation of an intent checkpoint through the live predictor path, one population family at a
time: runs the validation set, the core test set and its mirror image, every held-out family and
every 30 s rest style through `IntentPredictor` (studies/intent/scoring.py: what is measured per
placement and the trigger rules), and writes docs/intent-evaluation.md from the scores.

Two checkpoints, two questions. The held-out report is of ``checkpoints/core_5x10.pt``, trained on
the core population only, so each held-out family is people of a kind it never saw: does the recipe
generalise? The shipped ``checkpoints/default.pt`` is the same recipe trained on the whole
population (every family; studies/intent/sessions.py ``train:all``): its figures on the same sets
are reported beside, marked as not held out (the test for people it has never seen the like of is
the independent generator, studies/intent/foreign.py).

    python -m studies.intent.evaluate --doc docs/intent-evaluation.md [--json FILE]
"""
from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from services.intent.checkpoint import CORE_CHECKPOINT, DEFAULT_CHECKPOINT, Checkpoint
from shared.runtime.config import Settings
from studies.intent.scoring import (POINT_NAMES, POSTERIOR_TARGET, RULES, TOL, LiveRun, curve, rest_triggers,
                                    run_live, score, settings_for, true_cells, within_tolerance)
from studies.intent.sessions import CORE, HELD_OUT, SessionSet, load_or_generate


@dataclass
class Family:
    """One evaluated part of the population: its sessions and their runs."""

    name: str
    ds: SessionSet
    runs: list[LiveRun]
    mirrored: bool = False


def _fraction(x: float) -> str:
    return "never" if not np.isfinite(x) else f"{x:.2f}"


def family_table(families: list[Family], gamma: float, rule: str) -> str:
    head = ("| family | placements | " + " | ".join(f"error {p}" for p in POINT_NAMES)
            + " | within tol. 75% | first trigger (median fraction of the reach) | triggers within tol."
            " | rest frames above gamma |\n|---|---:|" + "---:|" * (len(POINT_NAMES) + 4) + "\n")
    rows = []
    for fam in families:
        sc = score(fam.runs, fam.ds, gamma, rule, fam.mirrored)
        tr = sc["trigger"]
        rows.append(f"| {fam.name} | {sc['placements']} | "
                    + " | ".join(f"{sc[p]['mean_err_cells']:.2f}" for p in POINT_NAMES)
                    + f" | {sc['75%']['within_tol']:.0%} | {_fraction(tr['median_fraction'])} | {tr['within_tol']:.0%}"
                    f" | {sc['rest_false_trigger_rate']:.2%} |")
    return head + "\n".join(rows) + "\n"


def targets_table(families: list[Family], gamma: float, rule: str) -> tuple[str, bool]:
    """Issue 12's floors on each held-out family."""
    lines = ["| family | error at release <= 0.5 | within tol. at 75% >= 90% | median first trigger <= 0.5 "
             "| triggers within tol. >= 90% | rest frames above gamma <= 1% |", "|---|:---:|:---:|:---:|:---:|:---:|"]
    all_met = True
    for fam in families:
        sc = score(fam.runs, fam.ds, gamma, rule, fam.mirrored)
        tr = sc["trigger"]
        checks = [(f"{sc['release']['mean_err_cells']:.2f}", sc["release"]["mean_err_cells"] <= 0.5),
                  (f"{sc['75%']['within_tol']:.1%}", sc["75%"]["within_tol"] >= 0.9),
                  (_fraction(tr["median_fraction"]), tr["median_fraction"] <= 0.5),
                  (f"{tr['within_tol']:.1%}", tr["within_tol"] >= 0.9),
                  (f"{sc['rest_false_trigger_rate']:.2%}", sc["rest_false_trigger_rate"] <= 0.01)]
        all_met &= all(ok for _, ok in checks)
        lines.append(f"| {fam.name} | " + " | ".join(f"{v} {'yes' if ok else 'NO'}" for v, ok in checks) + " |")
    return "\n".join(lines) + "\n", all_met


def rules_table(families: list[Family], gamma: float) -> str:
    """Each rule on each family: median first trigger / triggers within tolerance / rest frames firing."""
    lines = ["| family | " + " | ".join(RULES) + " |", "|---|" + ":---:|" * len(RULES)]
    for fam in families:
        cells = []
        for rule in RULES:
            sc = score(fam.runs, fam.ds, gamma, rule, fam.mirrored)
            tr = sc["trigger"]
            cells.append(f"{_fraction(tr['median_fraction'])} / {tr['within_tol']:.0%} / {sc['rest_false_trigger_rate']:.2%}")
        lines.append(f"| {fam.name} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def calibration_table(fam: Family, bins: int = 10) -> str:
    """Reach frames (the hand moving .. the release) binned by the posterior's mass within tolerance of
    the argmax: the mean of that mass against how often the argmax was within tolerance."""
    cells = true_cells(fam.ds, fam.mirrored)
    prob, ok = [], []
    for s, run in enumerate(fam.runs):
        for p in fam.ds.placements(s):
            _, start, _, release, _ = fam.ds.times[p]
            k = np.flatnonzero((run.t >= start) & (run.t <= release))
            prob.append(run.q["posterior"][k])
            ok.append(within_tolerance(run.cell[k] - cells[p]))
    prob, ok = np.concatenate(prob), np.concatenate(ok)
    edges = np.quantile(prob, np.linspace(0, 1, bins + 1))
    which = np.clip(np.searchsorted(edges, prob, side="right") - 1, 0, bins - 1)
    lines = ["| frames | posterior mass within tol. (mean) | argmax within tol. (share) |", "|---:|---:|---:|"]
    for b in range(bins):
        sel = which == b
        if sel.any():
            lines.append(f"| {int(sel.sum())} | {prob[sel].mean():.2f} | {ok[sel].mean():.2f} |")
    return "\n".join(lines) + "\n"


def rest_table(rests: dict[str, list[LiveRun]], gamma: float) -> str:
    lines = ["| rest style | 30 s rests | max p_hat | " + " | ".join(f"{rule}: rests with a trigger (frames)" for rule in RULES)
             + " |", "|---|---:|---:|" + "---:|" * len(RULES)]
    for style, runs in rests.items():
        res = [rest_triggers(runs, gamma, rule) for rule in RULES]
        lines.append(f"| {style} | {res[0]['sessions']} | {res[0]['max_p_hat']:.3f} | "
                     + " | ".join(f"{r['with_trigger']} ({r['frames_above']} of {r['frames']})" for r in res) + " |")
    return "\n".join(lines) + "\n"


def curve_table(families: list[Family], gammas: list[float], rule: str) -> str:
    ds = SessionSet.concat([f.ds for f in families if not f.mirrored])
    runs = [r for f in families if not f.mirrored for r in f.runs]
    lines = ["| gamma | first trigger, median fraction of the reach | triggered before the release "
             "| error at the trigger (cells) | triggers within tol. | before the hand moved | rest frames above gamma |",
             "|---:|---:|---:|---:|---:|---:|---:|"]
    for row in curve(runs, ds, gammas, rule):
        lines.append(f"| {row['gamma']:.2f} | {_fraction(row['median_fraction'])} | {row['triggered_before_release']:.0%} "
                     f"| {row['mean_err_cells']:.2f} | {row['within_tol']:.0%} | {row['before_hand_moved']:.0%} "
                     f"| {row['rest_false_trigger_rate']:.2%} |")
    return "\n".join(lines) + "\n"


def evaluate(ckpt: Checkpoint, settings: Settings, cache: Path, progress: bool = True
             ) -> tuple[list[Family], dict[str, list[LiveRun]]]:
    """Runs of the validation set, the core test set, its mirror image, every held-out family and every
    30 s rest style."""
    from studies.intent.sessions import REST_STYLES

    val = load_or_generate("val", settings, cache, progress)
    core = load_or_generate("test", settings, cache, progress)
    families = [Family(VALIDATION, val, run_live(ckpt, val, settings, progress=progress, desc="validation")),
                Family("core (unseen participants)", core, run_live(ckpt, core, settings, progress=progress,
                                                                    desc="core")),
                Family("core, mirrored (left-handed copies)", core,
                       run_live(ckpt, core, settings, mirrored=True, progress=progress, desc="core, mirrored"), True)]
    for name in HELD_OUT:
        ds = load_or_generate(f"test:{name}", settings, cache, progress)
        families.append(Family(f"held out: {name}", ds, run_live(ckpt, ds, settings, progress=progress, desc=name)))
    rests = {style: run_live(ckpt, load_or_generate(f"rest:{style}", settings, cache, progress), settings,
                             progress=progress, desc=f"rest: {style}")
             for style in REST_STYLES}
    return families, rests


def _parts(families: list[Family]) -> tuple[list[Family], list[Family], list[Family]]:
    """The held-out families, the validation one, and every one but validation."""
    return ([f for f in families if f.name.startswith("held out")], [f for f in families if f.name == VALIDATION],
            [f for f in families if f.name != VALIDATION])


def write_doc(path: Path, ckpt: Checkpoint, ckpt_name: str, families: list[Family], rests: dict[str, list[LiveRun]],
              gamma: float, shipped: tuple[Checkpoint, str, list[Family], dict[str, list[LiveRun]]] | None = None) -> bool:
    held_out, validation, tested = _parts(families)
    floors = {rule: targets_table(held_out, gamma, rule) for rule in RULES}
    met = floors["paper"][1]
    info = ckpt.dataset
    gammas = [round(g, 2) for g in np.arange(0.1, 0.71, 0.05)]
    lines = [
        "# Intent model: evaluation on people it has never seen",
        "",
        "Written by `python -m studies.intent.evaluate --doc docs/intent-evaluation.md`; do not edit by hand.",
        "Every figure comes from the live predictor path: each session's feature frames go one by one "
        "through the service's own `IntentPredictor` (its resets and body calibration included), "
        "as the service receives them; no truth reaches it.",
        "",
        f"- checkpoint: `{ckpt_name}` ({ckpt.arch}, hidden {ckpt.model_kwargs.get('hidden')}, grid "
        f"{ckpt.shape[0]}x{ckpt.shape[1]}, body calibration window {ckpt.body.get('window_s', '-')} s)",
        f"- trained on the set `{info.get('train')}`: {info.get('n_train_sessions')} sessions, "
        f"{info.get('n_train_placements')} placements of core participants (each also mirrored), early stopping on "
        f"`{info.get('val')}`; best epoch {ckpt.metrics.get('best_epoch')} of {ckpt.metrics.get('epochs_run')}, "
        f"{ckpt.metrics.get('train_s', 0):.0f} s on this machine's CPU",
        "- core population (what training sees): "
        + ", ".join(f"{dim} in {{{', '.join(v)}}}" for dim, v in CORE.items()),
        "- each held-out family is the core population with one dimension moved to values training never saw: "
        + "; ".join(f"{name}: {', '.join(f'{d} = {v}' for d, v in over.items())}" for name, over in HELD_OUT.items()),
        f"- gamma = {gamma} (`planner.gamma`); tolerance |di| <= {TOL[0]}, |dj| <= {TOL[1]} cells; the errors are "
        "of the argmax of `p_bar`, in cells",
        "",
    ]
    for rule in RULES:
        lines += [f"## Issue 12's floors on each held-out family ({rule} rule, gamma {gamma})", "", floors[rule][0],
                  f"All met: {'yes' if floors[rule][1] else 'NO'}.", ""]
    lines += ["## The rules side by side (gamma " + str(gamma) + "): median first trigger / triggers within tol. / "
              "rest frames firing", "", RULE_NOTES, "", rules_table(families, gamma)]
    lines += ["## Is the posterior a probability? (validation sessions, reach frames)", "",
              calibration_table(validation[0]) if validation else "", ""]
    for rule in RULES:
        lines += [f"## Every family ({rule} rule)", "", family_table(tested, gamma, rule)]
    lines += ["## 30 s rests of every rest style (no placement at all)", "", rest_table(rests, gamma)]
    if shipped is not None:
        s_ckpt, s_name, s_families, s_rests = shipped
        s_held_out, _, s_tested = _parts(s_families)
        s_info = s_ckpt.dataset
        lines += ["## The shipped model, trained on every family (not a held-out test)", "",
                  f"`{s_name}`: the same recipe trained on the set `{s_info.get('train')}` "
                  f"({s_info.get('n_train_sessions')} sessions, {s_info.get('n_train_placements')} placements of the "
                  f"whole population, each also mirrored; early stopping on `{s_info.get('val')}`; best epoch "
                  f"{s_ckpt.metrics.get('best_epoch')} of {s_ckpt.metrics.get('epochs_run')}). Every family below is "
                  "part of what it was trained on (other participants), so these rows say what the service "
                  "does for such people, not how it generalises; docs/intent-foreign.md tries it on people of "
                  "another generator.", "",
                  "Issue 12's floors (paper rule):", "",
                  targets_table(s_held_out, gamma, "paper")[0], "",
                  family_table(s_tested, gamma, "paper"), "",
                  rest_table(s_rests, gamma)]
    for rule in RULES:
        lines += [f"## Trade-off of the {rule} rule (all held-out families pooled)", "", curve_table(held_out, gammas, rule)]
        if validation:
            lines += ["On the validation sessions (where a rule is chosen):", "", curve_table(validation, gammas, rule)]
    lines += [NOTES]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines))
    return met


VALIDATION = "validation (early stopping; rules are chosen here)"
RULE_NOTES = (f"paper: p_hat > gamma. concentrated: p_hat x (share of p_bar's mass in the tolerance box) > gamma. "
              f"posterior: p_hat > gamma and the per-cell posterior behind p_bar (services/intent/posterior.py) "
              f"puts >= {POSTERIOR_TARGET:.0%} of its mass within tolerance of the argmax.")

NOTES = """## How to read it

- A fraction of the reach is (t - t0) / (arrive - t0): 0 when the hand starts moving, 1 when the cube
  touches the table; a negative first trigger fired before the hand moved; "never" means fewer than
  half of the placements triggered before their release.
- A rest frame is one outside every placement's request..done; the 30 s rests are separate sessions
  with no placement, one table row per rest style (fidgets included).
- Why hovering rests are not a held-out family: a model trained without them (hover styles held out,
  everything else as here) was quiet in every 30 s rest of the other styles but passed gamma in 6 of
  6 rests with the hand hovering over the grid (max p_hat 0.52, 56 % of their frames), and its
  hovering family fired at a median 0.05 of the reach with 59 % of the triggers within tolerance: a
  hand held still above a cell is what a placement about to land looks like, unless the model has
  seen people rest that way. So they are trained on, and a rest in the lap (the hand rising from
  below the table edge) is the held-out rest instead.
- Rests laid on the grid (rest style `grid`, 2026-12-15): the independently written generator's
  people who laid their palm on the grid's far row (docs/intent-foreign.md) showed a way to rest
  that the population did not have. It is a held-out family of the core model, which passes gamma
  in each of its six 30 s grid rests (the rest gate on: the palm's fidgets open it) and has 70 % of
  its first triggers within tolerance there; the shipped model, trained on it, none and 94 %.
- The shipped model beside the core one, on the same sets (not held out for the shipped one): it
  is right more often where the core model was weakest (first triggers within tolerance:
  left-handed 90 -> 92 %, rests in the lap 88 -> 90 %, grid 70 -> 94 %), a little less on the core
  people (92 -> 89 %), a first trigger 0.01 to 0.07 of the reach later, and more rest frames above
  gamma (at most 0.78 %, in the lap; none of the 30 s rests). On the other generator's people its
  triggers are right far more often (docs/intent-foreign.md).
- Which rule the planner uses: the paper's by default (`planner.gamma` on `Heatmap.p_hat`). At the planner's
  gamma the posterior rule has at least 90 % of its first triggers within tolerance on every family
  here, where the paper's has not (rests in the lap, left-handed), for a median first trigger about
  0.05 to 0.09 of the reach later. Its trigger is set by the target of 90 %, not by gamma (its curve
  hardly moves for gamma below 0.3) nor by a threshold fitted to any set, and the calibration table
  shows the target means what it says on the validation sessions (slightly optimistic above 0.9).
  The planner can use it (`planner.trigger = posterior`, with `intent.posterior` on: intent
  publishes the mass as `Heatmap.p_within`; `handover study --trigger posterior`, `--ablation
  trigger`); the paper's rule stays the default: in the case study it left ready 0.13 s later for
  the same start-to-grab gain (docs/study-results/ablations.md). The NNLS costs about 0.1 ms per map (p50,
  `python -m bench.intent`). None of the three rules is earlier than the paper's for the same share
  of right triggers.
- Why no rule meets the first trigger by half the reach with 90 % right: on the validation sessions
  every rule here, and the paper's with 1, 3, 5 or 10 maps in p_bar instead of 10 (measured on the
  same model outputs), lies on one curve, about 80 % right at a median of 0.5 of the reach and 90 %
  at about 0.6. At half the reach the argmax is within tolerance for 79 % of the validation
  placements (the newest raw map: 80 %), and the posterior, a probability (the calibration table),
  says as much, so a threshold cannot find the right half early: the map does not yet know. The
  early wrong triggers are mostly off along the reach (|di| 2 to 3 rows: how far the hand will go),
  and 5 to 15 % of a person's reaches change target at 35 to 55 % of the reach
  (services/robot_sim/placement.py). The floor needs a map that is right earlier (a model matter),
  not another threshold.
- Reach cues do not move that curve (measured, not shipped): a model given the palm through a Kalman
  track that undoes palm/elbow swaps, the current movement's time and onset point and the person's
  reach tempo from their earlier reaches (services/intent/reach.py, `train --cues true`), trained
  with the same recipe, seed and data as one without (the first 60 training sessions, 12 epochs;
  its validation loss lower, 25.5 against 30.5), had its argmax within tolerance on the validation
  sessions at 0.3 / 0.4 / 0.5 / 0.75 of the reach for 34 / 60 / 75 / 92 % of the placements, against
  41 / 65 / 79 / 92 % without, and the paper's rule on the same curve: 81 % right at a median 0.53,
  84 % at 0.57, 92 % at 0.71 (gamma 0.2, 0.25, 0.35), against 83 % at 0.56, 88 % at 0.62, 90 % at
  0.72 (gamma 0.2, 0.25, 0.3). The same two models (trained on noisy frames) on validation people
  recorded with no sensing noise, swaps or dropouts reached 90 % right at 0.61 and 0.62 of the
  reach, no earlier than with the noise.
- The data are simulated people (services/robot_sim/person_style.py) seen through perception's
  truth-mode sensing model, not the paper's recordings.
"""


def _repo_name(path: Path) -> str:
    try:
        return str(path.resolve().relative_to(Path(__file__).resolve().parents[2]))
    except ValueError:
        return str(path)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="evaluate an intent checkpoint through the live predictor path")
    ap.add_argument("--checkpoint", type=Path, default=CORE_CHECKPOINT,
                    help="the checkpoint of the held-out report (default: the core-trained one)")
    ap.add_argument("--shipped", type=Path, default=DEFAULT_CHECKPOINT,
                    help="the shipped checkpoint, reported beside it (trained on every family); 'none': skip")
    ap.add_argument("--cache", type=Path, default=Path("var/intent/sessions"))
    ap.add_argument("--gamma", type=float, default=None, help="default: planner.gamma")
    ap.add_argument("--doc", type=Path, default=None, help="write the markdown report here")
    ap.add_argument("--json", type=Path, default=None, help="write the metrics as JSON here")
    ap.add_argument("--plot", type=Path, default=None, help="write the figure (error along the reach, per family) "
                                                            "as PNG here")
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    ckpt = Checkpoint.load(args.checkpoint)
    settings = settings_for(ckpt)
    gamma = settings.planner.gamma if args.gamma is None else args.gamma
    families, rests = evaluate(ckpt, settings, args.cache, not args.no_progress)
    shipped = None
    if str(args.shipped) != "none" and args.shipped.resolve() != args.checkpoint.resolve():
        s_ckpt = Checkpoint.load(args.shipped)
        s_families, s_rests = evaluate(s_ckpt, settings_for(s_ckpt), args.cache, not args.no_progress)
        shipped = (s_ckpt, _repo_name(args.shipped), s_families, s_rests)
    print(family_table(families, gamma, "paper"))
    print(rest_table(rests, gamma))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        def scores(fams, rs):
            return {"families": {f.name: {rule: score(f.runs, f.ds, gamma, rule, f.mirrored) for rule in RULES}
                                 for f in fams},
                    "rests": {s: {rule: rest_triggers(r, gamma, rule) for rule in RULES} for s, r in rs.items()}}

        out = scores(families, rests)
        if shipped is not None:
            out["shipped"] = scores(shipped[2], shipped[3])
        args.json.write_text(json.dumps(out, indent=1))
    if args.plot:
        from studies.intent.plots import evaluation

        print(f"wrote {evaluation(families, gamma, args.plot)}")
    if args.doc:
        met = write_doc(args.doc, ckpt, _repo_name(args.checkpoint), families, rests, gamma, shipped)
        print(f"wrote {args.doc}; issue 12's floors {'met' if met else 'NOT met'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

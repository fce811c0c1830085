"""`handover study` (and `python -m studies.study`): the paper's case study in one command.

    handover study --out var/study                       # the paper's design: 15 x 6 x 11, all cores
    handover study --participants 2 --trials 2 --slots 2 --workers 1 --out /tmp/tiny
    handover study --engine ray --address auto --out /shared/study   # on a Ray cluster (docs/study.md)

Every placement goes into the control service's SQLite store (``--db``, default ``control.db``), the
study's JSON file into ``OUT/study.json`` and its report into ``OUT/report.md`` with the figures.
Prints the headline table at the end. Exit status 0 when every trial ran, 1 when some failed, 2 on
bad options.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any, Sequence

from pydantic import ValidationError

OPTIONS = ("participants", "trials", "slots", "perception", "features", "gamma", "h", "eps", "planner", "stages",
           "trigger", "seed", "participant_seed_base", "safety", "v_h", "v_h_mode", "v_h_floor")


def _grid(text: str) -> tuple[int, int]:
    try:
        n, m = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"grid is NxM, e.g. 5x10, not {text!r}") from None
    return n, m


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from studies.study.config import STAGES, StudyConfig
    from studies.study.engines import ENGINES

    fields = StudyConfig.model_fields
    for name in OPTIONS:
        f, flag = fields[name], "--" + name.replace("_", "-")
        help_ = f"{f.description} (default {'the settings' if f.default is None else f.default})"
        if name in ("perception", "features", "planner", "safety", "v_h_mode", "trigger"):
            choices = f.annotation.__args__
            choices = choices[0].__args__ if name in ("v_h_mode", "trigger") else choices  # Literal[...] | None
            parser.add_argument(flag, choices=choices, default=None, help=help_)
        elif name == "stages":
            parser.add_argument(flag, choices=STAGES, default=None, help=help_)
        else:
            parser.add_argument(flag, type=float if name in ("gamma", "eps", "v_h", "v_h_floor") else int, default=None, help=help_)
    parser.add_argument("--grid", type=_grid, default=None, help="grid NxM (default: the settings', 5x10)")
    parser.add_argument("--out", type=Path, required=True, help="folder for study.json, report.md and the figures")
    parser.add_argument("--db", type=Path, default=None, help="SQLite store (default: control.db of the settings)")
    parser.add_argument("--engine", choices=ENGINES, default="local", help="local processes (default) or ray")
    parser.add_argument("--workers", type=int, default=None, help="worker processes / Ray CPUs (default: all cores)")
    parser.add_argument("--address", default=None, help="ray: an existing cluster (auto, ray://host:10001)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--report-only", action="store_true",
                        help="run nothing: analyse OUT/study.json (or an ablation's) again and rewrite the report")
    from studies.study.ablation import ABLATIONS

    parser.add_argument("--ablation", choices=list(ABLATIONS), default=None,
                        help="run the study once per variant of this option; OUT/ablation.md has a row each")


def config_from_args(args: argparse.Namespace):
    from studies.study.config import StudyConfig

    given: dict[str, Any] = {k: getattr(args, k) for k in OPTIONS if getattr(args, k, None) is not None}
    if args.grid is not None:
        given["grid"] = args.grid
    return StudyConfig(**given)


def run(args: argparse.Namespace, settings) -> int:
    from services.control.store import Store
    from studies.study.report import headline_table
    from studies.study.runner import run_study

    if args.report_only:
        from studies.study.ablation import rewrite_ablation
        from studies.study.runner import rewrite_report

        if (args.out / "ablation.json").is_file():
            print(f"ablation: {rewrite_ablation(args.out)}")
        elif (args.out / "study.json").is_file():
            print(f"report: {rewrite_report(args.out)}")
        else:
            print(f"{args.out} has no study.json or ablation.json", file=sys.stderr)
            return 2
        return 0
    try:
        config = config_from_args(args)
    except ValidationError as exc:
        print("bad study options:", file=sys.stderr)
        for err in exc.errors():
            where = ".".join(map(str, err["loc"])) or "options"
            print(f"  {where}: {err['msg']}", file=sys.stderr)
        return 2
    if args.workers is not None and args.workers < 1:
        print(f"--workers must be >= 1, not {args.workers}", file=sys.stderr)
        return 2
    if args.address and args.engine != "ray":
        print("--address is for --engine ray", file=sys.stderr)
        return 2
    kwargs = {"engine": args.engine, "workers": args.workers, "address": args.address,
              "base_settings": settings.model_dump(mode="json"), "progress": not args.no_progress}
    from studies.study.runner import preflight

    try:
        preflight(config, kwargs["base_settings"])
    except ValueError as exc:
        print(f"the study cannot run: {exc}", file=sys.stderr)
        return 2
    if args.ablation:
        return _ablation(args, config, kwargs, settings)
    store = Store(args.db or settings.control.db)
    try:
        summary = run_study(config, args.out, store=store, **kwargs)
    finally:
        store.close()
    run_ = summary["run"]
    print(f"study {run_['study_id']}: {config.placements} placements in {run_['wall_s']:.1f} s "
          f"({run_['placements_per_s']:.2f} placements/s, {run_['workers']} workers, engine {run_['engine']})")
    print("\n".join(headline_table(summary["analysis"])))
    print(f"report: {summary['report']}")
    return 1 if run_["trials_failed"] else 0


def _ablation(args: argparse.Namespace, config, kwargs: dict[str, Any], settings) -> int:
    from services.control.store import Store
    from studies.study.ablation import run_ablation, variants

    try:
        variants(args.ablation, config)
    except (ValueError, ValidationError) as exc:
        print(f"bad ablation: {exc}", file=sys.stderr)
        return 2
    store = Store(args.db or settings.control.db)
    try:
        rows = run_ablation(args.ablation, config, args.out, store=store, **kwargs)
    finally:
        store.close()
    print((Path(args.out) / "ablation.md").read_text())
    return 1 if any(r["failed"] for r in rows) else 0


def main(argv: Sequence[str] | None = None, prog: str = "python -m studies.study") -> int:
    from shared.runtime.config import add_config_arguments, settings_from_args

    parser = argparse.ArgumentParser(prog=prog, description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(parser)
    add_config_arguments(parser)
    args = parser.parse_args(argv)
    return run(args, settings_from_args(args))

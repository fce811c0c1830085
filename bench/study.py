"""Study throughput: placements per CPU-second and per wall second, and the scaling from 1 to N workers.

    python -m bench.study [--participants 2] [--trials 4] [--slots 6] [--workers 1 2]

Runs the same small study (studies/study, the local engine, the lockstep harness) once per worker
count. CPU time is this process's plus its reaped worker processes' (``RUSAGE_CHILDREN``), so it
includes each worker's start-up (imports, the model, MuJoCo); wall time is from the plan to the
report. Scaling = wall(1 worker) / wall(N workers); on a machine shared with other work it is lower
than the core count says (the load average is printed and stored beside the numbers). The runs also
check that the per-placement results are the same for every worker count.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import tempfile
import time
from pathlib import Path

from bench.common import print_table, write_results
from studies.study.config import StudyConfig
from studies.study.runner import run_study


def _cpu() -> float:
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def measure(config: StudyConfig, workers: int) -> dict:
    with tempfile.TemporaryDirectory(prefix="handover-bench-study-") as tmp:
        cpu0, wall0, load0 = _cpu(), time.perf_counter(), os.getloadavg()
        summary = run_study(config, Path(tmp), workers=workers, progress=False)
        wall, cpu = time.perf_counter() - wall0, _cpu() - cpu0
        rows = json.loads((Path(tmp) / "study.json").read_text())["placements"]
    n = len(rows)
    return {"workers": workers, "placements": n, "done": sum(r["status"] == "done" for r in rows),
            "wall_s": wall, "cpu_s": cpu, "placements_per_cpu_s": n / cpu, "placements_per_wall_s": n / wall,
            "load_before": load0, "rows": rows, "failed_trials": summary["run"]["trials_failed"]}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--participants", type=int, default=2)
    ap.add_argument("--trials", type=int, default=4)
    ap.add_argument("--slots", type=int, default=6)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    args = ap.parse_args(argv)
    config = StudyConfig(participants=args.participants, trials=args.trials, slots=args.slots)
    runs = [measure(config, w) for w in args.workers]
    base = runs[0]
    identical = all(r["rows"] == base["rows"] for r in runs)
    for r in runs:
        r["scaling"] = base["wall_s"] / r["wall_s"]
    print(f"study {args.participants} x {args.trials} x {args.slots} ({base['placements']} placements), "
          f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f}; same results for every worker count: "
          f"{identical}")
    print_table(["workers", "placements", "wall s", "CPU s", "placements / CPU s", "placements / wall s",
                 f"scaling vs {base['workers']}"],
                [[r["workers"], f"{r['done']}/{r['placements']}", f"{r['wall_s']:.1f}", f"{r['cpu_s']:.1f}",
                  f"{r['placements_per_cpu_s']:.3f}", f"{r['placements_per_wall_s']:.3f}", f"{r['scaling']:.2f}"]
                 for r in runs])
    result = {"config": config.model_dump(mode="json"), "cpus": os.cpu_count(), "identical_results": identical,
              "runs": [{k: v for k, v in r.items() if k != "rows"} for r in runs]}
    write_results("study", result)
    return result


if __name__ == "__main__":
    main()

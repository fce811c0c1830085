"""Fidelity of the lockstep harness: the same trials through the realtime distributed stack and in lockstep.

    python -m bench.fidelity [--slots 4] [--participant-seed 9000000] [--seed 0] [--rate 1.0]

Starts the whole stack under supervisord on free loopback ports (no rendering: cubes from the object
truth, as the study's truth mode), runs a preemptive and a reactive trial of the same held-out
participant and slots through the HTTP API, stops the stack, then runs the same two trials as the
study does (studies/study/trial.py `run_trial`) and prints the per-placement response and
start-to-grab times of both and their differences.

They cannot agree exactly, and the table says by how much they do not: the stack charges real
compute (and waits for CPUs on a loaded machine), its planner ticks on the wall clock, and its
perception service draws its sensing noise from one generator since it started while lockstep seeds
it per trial; the person's motion itself is the same (seeded per placement). The summary gives the
mean and largest absolute difference per metric and the mean signed difference (lockstep - stack).
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path
from statistics import mean

import httpx

from bench.common import free_port, print_table, write_results
from services.control.trials import random_slots
from shared.runtime.config import Settings
from studies.study.config import settings_overrides, StudyConfig
from studies.study.trial import TrialJob, run_trial
from tools.stack import Stack

METRICS = ("response_time", "start_to_grab")


def realtime(slots: list[list[int]], participant_seed: int, seed: int, rate: float) -> dict[str, list[dict]]:
    tmp = Path(tempfile.mkdtemp(prefix="handover-bench-fidelity-"))
    settings = Settings(zenoh={"router": f"tcp/127.0.0.1:{free_port()}"}, run_dir=tmp / "run",
                        control={"port": free_port(), "db": str(tmp / "handover.db")},
                        sim={"cameras": False}, perception={"detection": {"source": "truth"}})
    stack = Stack(settings)
    out: dict[str, list[dict]] = {}
    try:
        stack.up(timeout=120)
        stack.wait_healthy(timeout=120)
        api = f"http://127.0.0.1:{settings.control.port}"
        for mode in ("preemptive", "reactive"):
            trial = httpx.post(f"{api}/trials", json={"mode": mode, "slots": slots, "participant_seed": participant_seed,
                                                      "seed": seed, "sim_rate": rate}, timeout=10).json()
            deadline = time.monotonic() + 60 + 30 * len(slots) / rate
            body = {"status": "pending"}
            while time.monotonic() < deadline and body["status"] in ("pending", "running"):
                time.sleep(0.5)
                body = httpx.get(f"{api}/trials/{trial['id']}", timeout=10).json()
            out[mode] = body.get("placements", [])
    finally:
        stack.down()
    return out


def lockstep(slots: list[list[int]], participant_seed: int, seed: int) -> dict[str, list[dict]]:
    overrides = settings_overrides(StudyConfig(participants=1, trials=2, slots=len(slots)))
    out = {}
    for mode in ("preemptive", "reactive"):
        res = run_trial(TrialJob(study_trial=0, participant=0, participant_seed=participant_seed, trial=0, mode=mode,
                                 slots=tuple(tuple(s) for s in slots), seed=seed, settings=overrides))
        out[mode] = [{"idx": p["idx"], "status": p["status"], **p["metrics"]} for p in res["placements"]]
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--slots", type=int, default=4)
    ap.add_argument("--participant-seed", type=int, default=9_000_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--rate", type=float, default=1.0, help="the stack's sim seconds per wall second")
    args = ap.parse_args(argv)
    slots = [list(s) for s in random_slots(Settings().grid, args.slots, args.seed)]
    rt = realtime(slots, args.participant_seed, args.seed, args.rate)
    ls = lockstep(slots, args.participant_seed, args.seed)
    rows, diffs = [], {m: [] for m in METRICS}
    for mode in ("preemptive", "reactive"):
        for a, b in zip(rt.get(mode, []), ls[mode]):
            row = [mode, a["idx"], f"{slots[a['idx']][0]},{slots[a['idx']][1]}"]
            for m in METRICS:
                x, y = a.get(m), b.get(m)
                d = None if x is None or y is None else y - x
                if d is not None:
                    diffs[m].append(d)
                row += ["-" if x is None else f"{x:.3f}", "-" if y is None else f"{y:.3f}",
                        "-" if d is None else f"{d:+.3f}"]
            rows.append(row)
    print(f"participant {args.participant_seed}, slots {slots}, stack at rate {args.rate}")
    print_table(["mode", "idx", "slot", "response stack", "response lockstep", "diff",
                 "grab stack", "grab lockstep", "diff"], rows)
    summary = {m: {"n": len(d), "mean_abs_s": mean(abs(x) for x in d) if d else None,
                   "max_abs_s": max(abs(x) for x in d) if d else None, "mean_signed_s": mean(d) if d else None}
               for m, d in diffs.items()}
    for m, s in summary.items():
        if s["n"]:
            print(f"{m}: mean |diff| {s['mean_abs_s']:.3f} s, max |diff| {s['max_abs_s']:.3f} s, "
                  f"mean lockstep - stack {s['mean_signed_s']:+.3f} s over {s['n']} placements")
    result = {"slots": slots, "participant_seed": args.participant_seed, "seed": args.seed, "rate": args.rate,
              "realtime": rt, "lockstep": ls, "differences": summary}
    write_results("fidelity", result)
    return result


if __name__ == "__main__":
    main()

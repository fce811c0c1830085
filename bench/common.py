"""Small helpers every benchmark uses: percentiles, a printed table, JSON results in bench/results/."""
from __future__ import annotations

import json
import platform
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from tools.ports import free_port  # noqa: F401 (the benchmarks' free port)

RESULTS = Path(__file__).resolve().parent / "results"


def percentiles(samples: Sequence[float], scale: float = 1.0) -> dict[str, float]:
    a = np.asarray(samples, dtype=float) * scale
    return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)),
            "mean": float(a.mean()), "n": int(a.size)}


def print_table(headers: Sequence[str], rows: Sequence[Sequence[Any]]) -> None:
    cells = [list(map(str, headers))] + [list(map(str, r)) for r in rows]
    widths = [max(len(row[i]) for row in cells) for i in range(len(headers))]
    for k, row in enumerate(cells):
        print("  ".join(c.ljust(w) for c, w in zip(row, widths)))
        if k == 0:
            print("  ".join("-" * w for w in widths))


def write_results(name: str, data: dict[str, Any]) -> Path:
    RESULTS.mkdir(parents=True, exist_ok=True)
    path = RESULTS / f"{name}.json"
    data = {"bench": name, "time": time.strftime("%Y-%m-%dT%H:%M:%S"), "machine": platform.machine(),
            "python": platform.python_version(), **data}
    path.write_text(json.dumps(data, indent=2))
    print(f"results written to {path}")
    return path


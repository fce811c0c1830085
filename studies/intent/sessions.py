"""Recorded sessions: simulated participants at the table for a while, seen through perception.

A session is what the intent service receives in a trial: the person rests (in their own rest
style, fidgeting), places a cube, withdraws, rests again, places the next one..., and perception's
truth-mode core (`PerceptionCore.on_skeleton`: the sensing model with its noise, dropouts, lost
frames and latency, then the feature extractor) turns the simulator's skeleton stream into feature
frames at ``rates.skeleton_hz``. Nothing in the frames says where a placement begins. The truth of
each placement (its cell and the times of its events) is kept beside the frames, for the labels and
the evaluation only.

The participants of a set are drawn from the simulated population (services/robot_sim/person_style.py)
restricted to families (`PersonStyle.draw(seed, within=...)`, `PersonStyle.families`): ``CORE`` is
the part of the population the model is trained on; each of ``HELD_OUT`` moves one dimension to a
part that training never sees.

    python -m studies.intent.sessions --name train --out var/intent/sessions/train_5x10.npz
"""
from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from shared.runtime.config import Settings
from services.robot_sim.person_style import RESTS, PersonStyle
from studies.lockstep import Lockstep
from studies.person import PersonSource

GENERATOR_VERSION = 1
#: the family labels training sees (`PersonStyle.families`); every other label of these dimensions is
#: held out. Hovering rests are trained on: a hand held still above the grid looks like a placement
#: about to land, and a model that never saw one measured confident about it in every 30 s rest
#: (docs/intent-evaluation.md, "How to read it").
CORE: dict[str, tuple[str, ...]] = {
    "stature": ("mid",), "side": ("right",), "rest": ("table", "hover", "hover_grid", "holding"),
    "reach": ("minjerk",), "gaze": ("head",),
}
#: each held-out family: the core population with one dimension moved outside it
HELD_OUT: dict[str, dict[str, tuple[str, ...]]] = {
    "stature extremes": {"stature": ("short", "tall")},
    "left-handed": {"side": ("left",)},
    "rests in the lap": {"rest": ("lap",)},
    "skewed reaches": {"reach": ("skewed",)},
    "eyes-only gaze": {"gaze": ("eyes",)},
    "rests laid on the grid": {"rest": ("grid",)},
}
#: every rest style of the population, each as likely as another when a set asks for several
REST_STYLES = RESTS
EVEN_RESTS = {style: 1.0 for style in RESTS}
#: the code a recorded session depends on; a cached set recorded with other code is recorded again
SOURCES = ("services/robot_sim", "services/perception", "shared/contract/features.py", "shared/workcell",
           "studies/intent/sessions.py", "studies/lockstep.py", "studies/person.py")


def source_fingerprint() -> str:
    """sha256 (first 16 hex digits) of the person, perception and recorder sources."""
    root = Path(__file__).resolve().parents[2]
    h = hashlib.sha256()
    for rel in SOURCES:
        paths = sorted((root / rel).rglob("*.py")) if (root / rel).is_dir() else [root / rel]
        for path in paths:
            h.update(str(path.relative_to(root)).encode())
            h.update(path.read_bytes())
    return h.hexdigest()[:16]


@dataclass(frozen=True)
class SetSpec:
    """A set of sessions: who (the families they are drawn within, a seed base), how many, how long."""

    participants: int
    placements: int  # per session
    seed: int
    families: dict[str, tuple[str, ...]] = field(default_factory=lambda: dict(CORE))
    rest_s: tuple[float, float] = (1.0, 6.0)  # the rest before each placement, uniform
    final_rest_s: tuple[float, float] = (4.0, 12.0)  # the rest after the last placement


def family_spec(name: str) -> dict[str, tuple[str, ...]]:
    """The families of a named population part: ``core`` or one of ``HELD_OUT``."""
    return dict(CORE) if name == "core" else {**CORE, **HELD_OUT[name]}


SETS: dict[str, SetSpec] = {
    "train": SetSpec(participants=200, placements=8, seed=31),
    "val": SetSpec(participants=16, placements=8, seed=32),
    "test": SetSpec(participants=16, placements=8, seed=33),
    # the whole population, held-out families included: what the shipped model is trained on (the
    # held-out report evaluates the core-trained one; docs/intent-evaluation.md)
    "train:all": SetSpec(participants=200, placements=8, seed=51, families={}),
    "val:all": SetSpec(participants=16, placements=8, seed=52, families={}),
    **{f"test:{name}": SetSpec(participants=16, placements=8, seed=34 + k, families=family_spec(name))
       for k, name in enumerate(HELD_OUT)},
    **{f"rest:{style}": SetSpec(participants=6, placements=0, seed=40 + k, families={"rest": (style,)},
                                final_rest_s=(30.0, 30.0)) for k, style in enumerate(REST_STYLES)},
    "tiny": SetSpec(participants=2, placements=2, seed=7, rest_s=(1.0, 2.0), final_rest_s=(1.0, 2.0)),
}


def draw_participants(spec: SetSpec) -> list[tuple[int, PersonStyle]]:
    """(seed, style) of each participant of the set: seeds from ``spec.seed * 100_000``, each drawn
    within the set's families (rest styles evenly, so a rare style is not rare here)."""
    base = spec.seed * 100_000
    return [(base + k, PersonStyle.draw(base + k, within=spec.families or None, rest_weights=EVEN_RESTS))
            for k in range(spec.participants)]


@dataclass
class SessionSet:
    """Sessions, frames concatenated (``offsets[s]:offsets[s + 1]`` are session s's frames), and
    the truth of every placement (``placement_session`` says whose; times are sim seconds)."""

    f: np.ndarray  # float32[N, k] world-frame features
    valid: np.ndarray  # bool[N, k]
    t: np.ndarray  # float64[N]
    offsets: np.ndarray  # int64[S + 1]
    participant: np.ndarray  # int64[S]
    placement_session: np.ndarray  # int64[P]
    cell: np.ndarray  # int64[P, 2]
    times: np.ndarray  # float64[P, 5]: request, start (t0: the hand moves), arrive, release, done
    grid: dict[str, Any]
    meta: dict[str, Any] = field(default_factory=dict)

    TIMES = ("request", "start", "arrive", "release", "done")

    def __len__(self) -> int:
        return len(self.offsets) - 1

    @property
    def shape(self) -> tuple[int, int]:
        return int(self.grid["n"]), int(self.grid["m"])

    def frames(self, s: int) -> slice:
        return slice(int(self.offsets[s]), int(self.offsets[s + 1]))

    def placements(self, s: int) -> np.ndarray:
        return np.flatnonzero(self.placement_session == s)

    def families(self, s: int) -> dict[str, str]:
        return self.meta["families"][s]

    def head(self, count: int) -> "SessionSet":
        """The first ``count`` sessions (with their placements)."""
        count = min(int(count), len(self))
        end = int(self.offsets[count])
        keep = self.placement_session < count
        return SessionSet(self.f[:end], self.valid[:end], self.t[:end], self.offsets[:count + 1], self.participant[:count],
                          self.placement_session[keep], self.cell[keep], self.times[keep], dict(self.grid),
                          {**self.meta, "families": self.meta["families"][:count]})

    def save(self, path: str | Path) -> None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(path, f=self.f, valid=self.valid, t=self.t, offsets=self.offsets,
                            participant=self.participant, placement_session=self.placement_session,
                            cell=self.cell, times=self.times, grid=json.dumps(self.grid), meta=json.dumps(self.meta))

    @classmethod
    def load(cls, path: str | Path) -> "SessionSet":
        with np.load(Path(path), allow_pickle=False) as z:
            return cls(z["f"], z["valid"], z["t"], z["offsets"], z["participant"], z["placement_session"],
                       z["cell"], z["times"], json.loads(str(z["grid"])), json.loads(str(z["meta"])))

    @classmethod
    def concat(cls, sets: list["SessionSet"]) -> "SessionSet":
        sizes = [len(s.f) for s in sets]
        counts = [len(s) for s in sets]
        frame_base = np.concatenate([[0], np.cumsum(sizes)[:-1]])
        session_base = np.concatenate([[0], np.cumsum(counts)[:-1]])
        return cls(
            f=np.concatenate([s.f for s in sets]), valid=np.concatenate([s.valid for s in sets]),
            t=np.concatenate([s.t for s in sets]),
            offsets=np.concatenate([[0]] + [s.offsets[1:] + b for s, b in zip(sets, frame_base)]).astype(np.int64),
            participant=np.concatenate([s.participant for s in sets]),
            placement_session=np.concatenate([s.placement_session + b for s, b in zip(sets, session_base)]),
            cell=np.concatenate([s.cell for s in sets]), times=np.concatenate([s.times for s in sets]),
            grid=dict(sets[0].grid), meta={**sets[0].meta, "families": sum((s.meta["families"] for s in sets), [])})


def record_session(settings: Settings, participant_seed: int, placements: list[tuple[int, int]],
                   rests: list[float], final_rest: float, sensing_seed: int, t_begin: float = 5.0,
                   perception: Any = None, style: PersonStyle | None = None) -> dict[str, Any]:
    """One participant's session: ``rests[k]`` seconds of rest, then placement k into ``placements[k]``,
    then ``final_rest``. Returns the feature frames and each placement's truth."""
    from services.perception.pipeline import PerceptionCore

    perception = perception or PerceptionCore(settings)
    perception.reset(seed=sensing_seed)
    person = PersonSource(settings, participant_seed, style=style.to_dict() if style else None, t=t_begin)
    harness = Lockstep(settings, person, features=perception.on_skeleton, detection=None, intent=None, planner=None)
    frames: list[Any] = []
    times: list[list[float]] = []
    t = t_begin
    for cell, rest in zip(placements, rests):
        frames += [feat for rec in harness.run_until(t + rest, dt=person.dt) for feat in rec.features]
        plan = person.start_placement(cell, seed=len(times), at=harness.t)
        times.append([plan.t_request, plan.t_start, plan.t_arrive, plan.t_release, plan.t_done])
        frames += [feat for rec in harness.run_until(plan.t_done, dt=person.dt) for feat in rec.features]
        t = harness.t
    frames += [feat for rec in harness.run_until(t + final_rest, dt=person.dt) for feat in rec.features]
    return {"f": np.stack([x.f for x in frames]), "valid": np.stack([x.valid for x in frames]),
            "t": np.array([x.t for x in frames]), "cells": [list(c) for c in placements], "times": times,
            "participant": participant_seed}


def generate(spec: SetSpec, settings: Settings | None = None, progress: bool = True) -> SessionSet:
    """Record a whole set; the same spec and settings give the same content."""
    from services.perception.pipeline import PerceptionCore

    settings = settings or Settings()
    settings = settings.model_copy(update={"perception": settings.perception.model_copy(update={"source": "truth"})})
    g = settings.grid
    rng = np.random.default_rng([spec.seed, 0x5E55])
    perception = PerceptionCore(settings)
    people = draw_participants(spec)
    sessions = []
    for participant, style in tqdm(people, desc="recording sessions", disable=not progress, file=sys.stderr,
                                   leave=False):
        cells = [(int(rng.integers(g.n)), int(rng.integers(g.m))) for _ in range(spec.placements)]
        rests = [float(rng.uniform(*spec.rest_s)) for _ in cells]
        sessions.append(record_session(settings, participant, cells, rests, float(rng.uniform(*spec.final_rest_s)),
                                       sensing_seed=int(rng.integers(2**31)), t_begin=float(rng.uniform(5.0, 30.0)),
                                       perception=perception, style=style))
    from shared.contract.features import FEATURE_NAMES, LAYOUT_VERSION

    lengths = [len(s["f"]) for s in sessions]
    meta = {"generator": "studies.intent.sessions", "version": GENERATOR_VERSION, "seed": spec.seed,
            "sources": source_fingerprint(), "families_spec": {k: list(v) for k, v in spec.families.items()},
            "families": [style.families() for _, style in people],
            "layout": LAYOUT_VERSION, "feature_names": list(FEATURE_NAMES), "skeleton_hz": settings.rates.skeleton_hz}
    grid = {"n": g.n, "m": g.m, "cell": g.cell, "x0": g.x0, "y_center": g.y_center, "table_z": g.table_z}
    return SessionSet(
        f=np.concatenate([s["f"] for s in sessions]).astype(np.float32),
        valid=np.concatenate([s["valid"] for s in sessions]),
        t=np.concatenate([s["t"] for s in sessions]),
        offsets=np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64),
        participant=np.array([s["participant"] for s in sessions], np.int64),
        placement_session=np.concatenate([[k] * len(s["cells"]) for k, s in enumerate(sessions)]).astype(np.int64),
        cell=np.array([c for s in sessions for c in s["cells"]], np.int64).reshape(-1, 2),
        times=np.array([tm for s in sessions for tm in s["times"]], np.float64).reshape(-1, 5),
        grid=grid, meta=meta)


def load_or_generate(name: str, settings: Settings | None = None, cache_dir: Path = Path("var/intent/sessions"),
                     progress: bool = True) -> SessionSet:
    """The named set from its cache file, recorded (and cached) when missing or recorded by other code."""
    settings = settings or Settings()
    if name not in SETS:
        raise ValueError(f"unknown session set {name!r}; one of {sorted(SETS)}")
    g = settings.grid
    path = Path(cache_dir) / f"{name.replace(':', '_').replace(' ', '_')}_{g.n}x{g.m}.npz"
    if path.is_file():
        ds = SessionSet.load(path)
        if (ds.meta.get("version") == GENERATOR_VERSION and ds.shape == (g.n, g.m)
                and ds.meta.get("sources") == source_fingerprint() and ds.grid.get("cell") == g.cell):
            return ds
    ds = generate(SETS[name], settings, progress)
    ds.save(path)
    return ds


def main(argv: list[str] | None = None) -> int:
    from shared.runtime.config import add_config_arguments, settings_from_args

    ap = argparse.ArgumentParser(description="record a set of sessions through perception's truth path")
    ap.add_argument("--name", choices=sorted(SETS), default="train", help="the set to record")
    ap.add_argument("--out", type=Path, required=True)
    add_config_arguments(ap)
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    ds = generate(SETS[args.name], settings_from_args(args))
    ds.save(args.out)
    print(f"wrote {args.out}: {len(ds)} sessions, {len(ds.cell)} placements, {len(ds.f)} frames, "
          f"{time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Placement dataset generator: simulated participants recorded through perception's truth path.

For each placement, the simulated person (services/robot_sim/person.py, the same kinematic model the
simulator runs, as the lockstep source `studies.person.PersonSource`) places a cube on a cell; the
lockstep harness (`studies.lockstep.Lockstep`, perception only) passes its skeleton at
``rates.skeleton_hz`` (30 Hz) through perception's truth-mode core (`PerceptionCore.on_skeleton`: the
sensing model with keypoint noise, head-pose noise, dropouts, lost frames, swaps and latency, then
the feature extractor), exactly the frames the intent service would receive. Nothing here
re-implements the person or the features.

One recorded trajectory runs from the placement request (the first feature frame carrying the new
``placement_id``, where the intent service resets its state) to ``tail_s`` after the release; the
perception path is warmed up for ``warmup_s`` before it so velocities are valid from the first frame,
as they are in the running system. Stored per trajectory (studies/intent/data.py): the frames, the
true cell and cube position, the participant, and the frame indices of the hand's motion start
(``t0``), the cube touching the table (``arrive``, in ``meta``) and the release.

Datasets (deterministic from their seed):

- ``default``: 76 trajectories by 15 participants (the paper recorded 76), cells uniform on the grid;
- ``large``: 600 trajectories by 60 participants.

Command: ``python -m studies.intent.dataset --name large --out var/intent/large.npz``.
"""
from __future__ import annotations

import argparse
import hashlib
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from shared.runtime.config import Settings
from studies.intent.data import PlacementSet
from studies.lockstep import Lockstep
from studies.person import PersonSource

GENERATOR_VERSION = 2
#: the code a recorded trajectory depends on; a cached dataset recorded with other code is re-recorded
SOURCES = ("services/robot_sim/person.py", "services/robot_sim/person_style.py", "services/robot_sim/placement.py",
           "services/robot_sim/person_model.py", "services/robot_sim/profiles.py", "services/robot_sim/world.py",
           "shared/workcell/geometry.py", "services/perception/sensing.py", "services/perception/features.py",
           "shared/contract/features.py", "services/perception/pipeline.py", "studies/intent/dataset.py",
           "studies/lockstep.py", "studies/person.py")


def source_fingerprint() -> str:
    """sha256 (first 16 hex digits) of the person, perception and generator sources."""
    root = Path(__file__).resolve().parents[2]
    h = hashlib.sha256()
    for rel in SOURCES:
        path = root / rel
        h.update(rel.encode())
        h.update(path.read_bytes() if path.is_file() else b"missing")
    return h.hexdigest()[:16]


@dataclass(frozen=True)
class DatasetSpec:
    participants: int
    placements: int  # total; spread as evenly as possible over the participants
    seed: int


DATASETS = {
    "default": DatasetSpec(participants=15, placements=76, seed=2022),
    "large": DatasetSpec(participants=60, placements=600, seed=2023),
    "tiny": DatasetSpec(participants=4, placements=12, seed=7),  # for tests
}


def record_placement(settings: Settings, participant_seed: int, placement_seed: int, cell: tuple[int, int],
                     sensing_seed: int, t_request: float = 10.0, warmup_s: float = 0.5,
                     tail_s: float = 0.4, perception: Any = None) -> dict[str, Any]:
    """One placement of one participant, as the feature frames the intent service would receive."""
    from services.perception.pipeline import PerceptionCore

    if perception is None:
        perception = PerceptionCore(settings)
    perception.reset(seed=sensing_seed)
    placement_id = 1 + placement_seed
    person = PersonSource(settings, participant_seed, t=t_request - warmup_s, placement_id=placement_id - 1)
    plan = person.start_placement(cell, seed=placement_seed, placement_id=placement_id, at=t_request)
    harness = Lockstep(settings, person, features=perception.on_skeleton, detection=None, intent=None, planner=None)
    # the features carry the placement id of the measurement they describe (perception's latency
    # delays the change by a frame): the trajectory starts where the intent service resets
    frames = [feat for rec in harness.run_until(plan.t_release + tail_s, dt=person.dt) for feat in rec.features
              if feat.placement_id == placement_id]
    ts_arr = np.array([feat.t for feat in frames])

    def first_at(t_event: float) -> int:
        return int(min(np.searchsorted(ts_arr, t_event - 1e-9), len(ts_arr) - 1))

    return {"f": np.stack([feat.f for feat in frames]), "valid": np.stack([feat.valid for feat in frames]),
            "t": ts_arr - t_request, "cell": plan.cell,
            "pos": plan.cube_pos, "participant": participant_seed, "release": first_at(plan.t_release),
            "t0": first_at(plan.t_start), "arrive": first_at(plan.t_arrive),
            "summary": {**plan.summary(), "t_request": t_request, "participant": participant_seed,
                        "placement_seed": placement_seed}}


def participant_ids(spec: DatasetSpec) -> list[int]:
    return [spec.seed * 1000 + k for k in range(spec.participants)]


def generate(spec: DatasetSpec, settings: Settings | None = None, progress: bool = True,
             only_participants: set[int] | None = None) -> PlacementSet:
    """Record a whole dataset; the same spec and settings give the same file content.

    ``only_participants`` records just those participants' trajectories, identical to theirs in the
    whole dataset (e.g. only the test participants)."""
    settings = settings or Settings()
    g = settings.grid
    rng = np.random.default_rng([spec.seed, 0x1D5])
    per = [spec.placements // spec.participants + (1 if k < spec.placements % spec.participants else 0)
           for k in range(spec.participants)]
    from services.perception.pipeline import PerceptionCore

    perception = PerceptionCore(settings.model_copy(
        update={"perception": settings.perception.model_copy(update={"source": "truth"})}))
    trajs = []
    bar = tqdm(total=spec.placements, desc="recording placements", disable=not progress, file=sys.stderr, leave=False)
    for k, count in enumerate(per):
        participant = spec.seed * 1000 + k
        for j in range(count):
            cell = (int(rng.integers(g.n)), int(rng.integers(g.m)))
            sensing_seed, t_request = int(rng.integers(2**31)), float(rng.uniform(5.0, 60.0))
            bar.update(1)
            if only_participants is not None and participant not in only_participants:
                continue
            trajs.append(record_placement(settings, participant, placement_seed=j, cell=cell,
                                          sensing_seed=sensing_seed, t_request=t_request, perception=perception))
    bar.close()
    from shared.contract.features import FEATURE_NAMES, LAYOUT_VERSION

    meta = {
        "generator": "studies.intent.dataset", "version": GENERATOR_VERSION, "seed": spec.seed,
        "sources": source_fingerprint(),
        "participants": spec.participants, "layout": LAYOUT_VERSION, "feature_names": list(FEATURE_NAMES),
        "skeleton_hz": settings.rates.skeleton_hz, "sensing": settings.perception.sensing.model_dump(),
        "plans": [tr["summary"] for tr in trajs],
    }
    grid = {"n": g.n, "m": g.m, "cell": g.cell, "x0": g.x0, "y_center": g.y_center, "table_z": g.table_z}
    return PlacementSet.from_trajectories(trajs, grid, meta)


def load_or_generate(name: str, settings: Settings | None = None, cache_dir: Path = Path("var/intent"),
                     progress: bool = True) -> PlacementSet:
    """The named dataset from its cache file, generated (and cached) when missing or stale."""
    settings = settings or Settings()
    if name not in DATASETS:
        raise ValueError(f"unknown dataset {name!r}; one of {sorted(DATASETS)}")
    g = settings.grid
    path = Path(cache_dir) / f"{name}_{g.n}x{g.m}.npz"
    if path.is_file():
        ds = PlacementSet.load(path)
        if (ds.meta.get("version") == GENERATOR_VERSION and ds.shape == (g.n, g.m)
                and ds.meta.get("sources") == source_fingerprint() and ds.grid.get("cell") == g.cell):
            return ds
    ds = generate(DATASETS[name], settings, progress)
    ds.save(path)
    return ds


def main(argv: list[str] | None = None) -> int:
    from shared.runtime.config import add_config_arguments, settings_from_args

    ap = argparse.ArgumentParser(description="record a placement dataset through perception's truth path")
    ap.add_argument("--name", choices=sorted(DATASETS), default="default")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--seed", type=int, default=None, help="override the dataset's seed")
    add_config_arguments(ap)
    args = ap.parse_args(argv)
    settings = settings_from_args(args)
    spec = DATASETS[args.name]
    if args.seed is not None:
        spec = DatasetSpec(spec.participants, spec.placements, args.seed)
    t0 = time.perf_counter()
    ds = generate(spec, settings)
    ds.save(args.out)
    print(f"wrote {args.out}: {len(ds)} trajectories, {len(np.unique(ds.participant))} participants, "
          f"{len(ds.f)} frames, {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The placement dataset format (one ``.npz`` file), its participant split and training batches.

A `PlacementSet` holds P recorded trajectories, frames concatenated:

- ``f`` float32[N, k], ``valid`` bool[N, k], ``t`` float64[N] (sim time of each frame, seconds);
- ``offsets`` int64[P + 1]: trajectory p is frames ``offsets[p]:offsets[p + 1]``;
- per trajectory: ``cell`` int64[P, 2] (true cell (i, j) of the placed object), ``pos`` float64[P, 3]
  (true object position at release), ``participant`` int64[P], ``release`` int64[P] (frame index,
  within the trajectory, of the first frame after the object left the hand), ``t0`` int64[P] (frame
  index of the start of the hand's motion), ``arrive`` int64[P] (frame index at which the cube
  touches the table: the end of the reach);
- ``grid`` (n, m, cell, x0, y_center) and ``meta`` (generator, seed, feature layout, names...).

Trajectory p has length T_p = offsets[p+1] - offsets[p]; frame t of it has confidence
c_t = 1 - exp(-5 t / T_p).
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from services.intent.labels import trajectory_labels
from services.intent.model import FeatureNormalizer


@dataclass
class PlacementSet:
    f: np.ndarray
    valid: np.ndarray
    t: np.ndarray
    offsets: np.ndarray
    cell: np.ndarray
    pos: np.ndarray
    participant: np.ndarray
    release: np.ndarray
    t0: np.ndarray
    arrive: np.ndarray
    grid: dict[str, Any]
    meta: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.offsets) - 1

    @property
    def feature_size(self) -> int:
        return int(self.f.shape[1])

    @property
    def lengths(self) -> np.ndarray:
        return np.diff(self.offsets)

    @property
    def shape(self) -> tuple[int, int]:
        return int(self.grid["n"]), int(self.grid["m"])

    def frames(self, p: int) -> slice:
        return slice(int(self.offsets[p]), int(self.offsets[p + 1]))

    # ---- construction -----------------------------------------------------------------------------
    @classmethod
    def from_trajectories(cls, trajs: list[dict[str, Any]], grid: dict[str, Any],
                          meta: dict[str, Any] | None = None) -> "PlacementSet":
        """From dicts with f[T, k], valid[T, k], t[T], cell, pos, participant, release, [t0, arrive].

        ``t0`` defaults to 0 and ``arrive`` to ``release``."""
        if not trajs:
            raise ValueError("no trajectories")
        lengths = [len(tr["f"]) for tr in trajs]
        return cls(
            f=np.concatenate([np.asarray(tr["f"], np.float32) for tr in trajs]),
            valid=np.concatenate([np.asarray(tr["valid"], bool) for tr in trajs]),
            t=np.concatenate([np.asarray(tr["t"], np.float64) for tr in trajs]),
            offsets=np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64),
            cell=np.array([tr["cell"] for tr in trajs], np.int64).reshape(-1, 2),
            pos=np.array([tr["pos"] for tr in trajs], np.float64).reshape(-1, 3),
            participant=np.array([tr["participant"] for tr in trajs], np.int64),
            release=np.array([tr["release"] for tr in trajs], np.int64),
            t0=np.array([tr.get("t0", 0) for tr in trajs], np.int64),
            arrive=np.array([tr.get("arrive", tr["release"]) for tr in trajs], np.int64),
            grid=dict(grid), meta=dict(meta or {}))

    def subset(self, idx: np.ndarray | list[int]) -> "PlacementSet":
        idx = np.asarray(idx, dtype=np.int64)
        sl = [self.frames(int(p)) for p in idx]
        cat = (lambda a: np.concatenate([a[s] for s in sl])) if len(idx) else (lambda a: a[:0])
        lengths = self.lengths[idx]
        return PlacementSet(cat(self.f), cat(self.valid), cat(self.t),
                            np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64),
                            self.cell[idx], self.pos[idx], self.participant[idx], self.release[idx],
                            self.t0[idx], self.arrive[idx], dict(self.grid), dict(self.meta))

    # ---- file -------------------------------------------------------------------------------------
    def save(self, path: str | Path) -> None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(path, f=self.f, valid=self.valid, t=self.t, offsets=self.offsets, cell=self.cell,
                            pos=self.pos, participant=self.participant, release=self.release, t0=self.t0, arrive=self.arrive,
                            grid=json.dumps(self.grid), meta=json.dumps(self.meta))

    @classmethod
    def load(cls, path: str | Path) -> "PlacementSet":
        with np.load(Path(path), allow_pickle=False) as z:
            return cls(z["f"], z["valid"], z["t"], z["offsets"], z["cell"], z["pos"], z["participant"],
                       z["release"], z["t0"], z["arrive"], json.loads(str(z["grid"])), json.loads(str(z["meta"])))

    # ---- split ------------------------------------------------------------------------------------
    def split_by_participant(self, seed: int = 0, val: float = 0.15, test: float = 0.2
                             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Trajectory indices (train, val, test); every participant lands in exactly one part."""
        parts = split_participants(self.participant, seed, val, test)
        return tuple(np.flatnonzero(np.isin(self.participant, part)) for part in parts)  # type: ignore[return-value]


def split_participants(participants: np.ndarray | list[int], seed: int = 0, val: float = 0.15,
                       test: float = 0.2) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Participant ids of (train, val, test): a seeded shuffle of the distinct ids, cut by fraction."""
    people = np.unique(np.asarray(participants))
    rng = np.random.default_rng(seed)
    people = people[rng.permutation(len(people))]
    n_test = max(1, int(round(test * len(people)))) if len(people) >= 3 else 0
    n_val = max(1, int(round(val * len(people)))) if len(people) >= 3 else 0
    return people[n_test + n_val:], people[n_test:n_test + n_val], people[:n_test]


@dataclass
class Batch:
    """Padded model inputs and labels of a set of trajectories."""

    x: torch.Tensor  # float[B, L, D]
    labels: torch.Tensor  # float[B, L, n, m]
    lengths: torch.Tensor  # int64[B]

    def __len__(self) -> int:
        return int(self.x.shape[0])

    def index(self, idx: torch.Tensor) -> "Batch":
        L = int(self.lengths[idx].max())
        return Batch(self.x[idx, :L], self.labels[idx, :L], self.lengths[idx])


def make_batch(ds: PlacementSet, norm: FeatureNormalizer, s_x: float = 1.0, s_y: float = 1.0) -> Batch:
    n, m = ds.shape
    lengths = ds.lengths
    L = int(lengths.max())
    x = np.zeros((len(ds), L, norm.input_size), np.float32)
    y = np.zeros((len(ds), L, n, m), np.float32)
    for p in range(len(ds)):
        sl = ds.frames(p)
        T = int(lengths[p])
        x[p, :T] = norm.transform(ds.f[sl], ds.valid[sl])
        y[p, :T] = trajectory_labels(n, m, tuple(ds.cell[p]), T, s_x, s_y)
    return Batch(torch.from_numpy(x), torch.from_numpy(y), torch.from_numpy(lengths.astype(np.int64)))

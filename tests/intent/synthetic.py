"""A small synthetic placement set for the intent tests (no simulator needed).

A hand moves with a minimum-jerk profile from a start pose to the centre of a random cell while the
head turns to the target a little before the hand arrives; features follow the paper's layout
(palm, elbow, shoulder, head position, head normal, gaze-table point psi, and their velocities).
"""
from __future__ import annotations

import numpy as np

from studies.intent.data import PlacementSet
from shared.contract.features import FEATURE_NAMES

NAMES = list(FEATURE_NAMES)


def synthetic_set(n: int = 5, m: int = 10, participants: int = 10, per_participant: int = 6, seed: int = 0,
                  cell: float = 0.08, x0: float = 0.45, dropout: float = 0.02) -> PlacementSet:
    rng = np.random.default_rng(seed)
    trajs = []
    dt = 1 / 30
    for person in range(participants):
        speed = rng.uniform(0.8, 1.3)
        for _ in range(per_participant):
            i, j = int(rng.integers(n)), int(rng.integers(m))
            target = np.array([x0 + (i + 0.5) * cell, -0.5 * m * cell + (j + 0.5) * cell, 0.02])
            target[:2] += rng.uniform(-0.3, 0.3, 2) * cell
            start = np.array([x0 + n * cell + 0.25, rng.uniform(-0.1, 0.3), 0.25])
            dur = speed * rng.uniform(0.9, 1.2)
            T = int(dur / dt) + 4
            tau = np.clip(np.arange(T) * dt / dur, 0, 1)[:, None]
            s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
            palm = start + (target - start) * s
            palm[:, 2] += 0.08 * np.sin(np.pi * tau[:, 0])
            shoulder = np.tile([start[0] + 0.3, 0.2, 0.45], (T, 1))
            elbow = 0.5 * (palm + shoulder) + np.array([0.05, 0.05, -0.1])
            head = np.tile([start[0] + 0.35, 0.0, 0.55], (T, 1))
            look = np.clip((np.arange(T) * dt - (dur - 0.6)) / 0.2, 0, 1)[:, None]
            gaze_pt = (1 - look) * np.array([x0 + n * cell / 2, 0.0, 0.0]) + look * target
            normal = gaze_pt - head
            normal /= np.linalg.norm(normal, axis=1, keepdims=True)
            psi = gaze_pt[:, :2] + rng.normal(0, 0.02, (T, 2))
            base = np.concatenate([palm, elbow, shoulder, head, normal, psi], 1)
            base += rng.normal(0, 0.01, base.shape)
            vel = np.vstack([np.zeros((1, base.shape[1])), np.diff(base, axis=0) / dt])
            f = np.concatenate([base, vel], 1).astype(np.float32)
            valid = rng.random(f.shape) > dropout
            f[~valid] = np.nan
            trajs.append({"f": f, "valid": valid, "t": np.arange(T) * dt, "cell": (i, j), "pos": target,
                          "participant": person, "release": T - 2, "t0": 0,
                          "arrive": T - 3})
    return PlacementSet.from_trajectories(
        trajs, {"n": n, "m": m, "cell": cell, "x0": x0, "y_center": 0.0},
        {"feature_names": NAMES, "layout": 1, "seed": seed, "generator": "tests.synthetic"})

"""The planner's collision world: table plane, the person (capsules + head sphere), cubes on the table.

Distances are signed clearances between the arm's spheres (kinematics.SPHERES) and every obstacle,
with each obstacle already inflated by its safety margin, so ``clearance >= 0`` means collision-free.
One `World` is used by STOMP's cost, by the dense validity check of its result, and by the OMPL
fallback's state validity checker (it is plain NumPy and picklable, so it crosses to the OMPL worker
process as is).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from services.planner.kinematics import LOWER, SPHERES, UPPER, sphere_centres
from shared.markers import CUBE_SIZE
from shared.schemas import HumanSkeleton


@dataclass(frozen=True)
class HumanGeometry:
    """Radii of the person's collision shapes (metres, before the safety margin)."""

    upper_arm: float = 0.055
    forearm: float = 0.045
    hand: float = 0.06
    hand_length: float = 0.08  # the hand capsule extends this far beyond the palm marker
    head: float = 0.12


@dataclass
class World:
    """Obstacles, each inflated by its margin. Capsules (C, 2, 3) + radii (C,), spheres (P, 3) + radii (P,)."""

    table_z: float = 0.0
    table_margin: float = 0.01
    capsules: np.ndarray = field(default_factory=lambda: np.zeros((0, 2, 3)))
    capsule_r: np.ndarray = field(default_factory=lambda: np.zeros(0))
    spheres: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    sphere_r: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def with_obstacles(self, capsules=(), capsule_r=(), spheres=(), sphere_r=()) -> "World":
        """A copy with extra obstacles (inflated radii given)."""
        caps = np.concatenate([self.capsules, np.asarray(capsules, float).reshape(-1, 2, 3)])
        cr = np.concatenate([self.capsule_r, np.asarray(capsule_r, float).reshape(-1)])
        sph = np.concatenate([self.spheres, np.asarray(spheres, float).reshape(-1, 3)])
        sr = np.concatenate([self.sphere_r, np.asarray(sphere_r, float).reshape(-1)])
        return World(self.table_z, self.table_margin, caps, cr, sph, sr)

    # ---- distances ---------------------------------------------------------------------------
    def sphere_clearance(self, centres: np.ndarray) -> np.ndarray:
        """Signed clearance (..., S) of every arm sphere to its nearest obstacle."""
        r = SPHERES.radius
        d = centres[..., 2] - r - self.table_z - self.table_margin
        d = np.where(SPHERES.on_base, np.inf, d)  # the base link is mounted on the table
        if len(self.capsules):
            a, b = self.capsules[:, 0], self.capsules[:, 1]  # (C, 3)
            ab = b - a
            denom = np.maximum(np.einsum("ci,ci->c", ab, ab), 1e-12)
            ap = centres[..., None, :] - a  # (..., S, C, 3)
            t = np.clip(np.einsum("...ci,ci->...c", ap, ab) / denom, 0.0, 1.0)
            diff = ap - t[..., None] * ab
            dc = np.sqrt(np.einsum("...i,...i->...", diff, diff)) - self.capsule_r - r[:, None]
            d = np.minimum(d, dc.min(axis=-1))
        if len(self.spheres):
            diff = centres[..., None, :] - self.spheres
            ds = np.sqrt(np.einsum("...i,...i->...", diff, diff)) - self.sphere_r - r[:, None]
            d = np.minimum(d, ds.min(axis=-1))
        return d

    def clearance(self, q: np.ndarray) -> np.ndarray:
        """Minimum signed clearance per configuration (...,)."""
        return self.sphere_clearance(sphere_centres(q)).min(axis=-1)

    def is_valid(self, q: np.ndarray) -> bool:
        q = np.asarray(q, float)
        return bool(np.all(q >= LOWER) and np.all(q <= UPPER) and self.clearance(q) >= 0.0)

    def path_clearance(self, path: np.ndarray, resolution: float = 0.02) -> float:
        """Minimum clearance along a joint path, checked every ``resolution`` rad of the largest joint step."""
        return float(self.clearance(densify(path, resolution)).min())

    def path_valid(self, path: np.ndarray, resolution: float = 0.02) -> bool:
        path = np.asarray(path, float)
        if np.any(path < LOWER - 1e-9) or np.any(path > UPPER + 1e-9):
            return False
        return self.path_clearance(path, resolution) >= 0.0


def densify(path: np.ndarray, resolution: float) -> np.ndarray:
    """Linear interpolation of a joint path so no joint moves more than ``resolution`` between samples."""
    path = np.asarray(path, float)
    if len(path) < 2:
        return path
    steps = np.maximum(1, np.ceil(np.abs(np.diff(path, axis=0)).max(axis=1) / resolution).astype(int))
    parts = [path[:1]]
    for k, n in enumerate(steps):
        s = np.arange(1, n + 1)[:, None] / n
        parts.append(path[k] + s * (path[k + 1] - path[k]))
    return np.concatenate(parts)


def human_obstacles(skel: HumanSkeleton, margin: float, geom: HumanGeometry = HumanGeometry()):
    """Capsules (upper arm, forearm, hand) and the head sphere of a skeleton, inflated by ``margin``."""
    fore = skel.palm - skel.elbow
    n = np.linalg.norm(fore)
    tip = skel.palm + (fore / n * geom.hand_length if n > 1e-6 else 0.0)
    capsules = np.stack([np.stack([skel.shoulder, skel.elbow]), np.stack([skel.elbow, skel.palm]),
                         np.stack([skel.palm, tip])])
    capsule_r = np.array([geom.upper_arm, geom.forearm, geom.hand]) + margin
    return capsules, capsule_r, skel.head_pos[None, :], np.array([geom.head + margin])


def cube_obstacles(positions: np.ndarray, margin: float):
    """Cubes resting on the table as spheres of the cube's half diagonal, inflated by ``margin``."""
    positions = np.asarray(positions, float).reshape(-1, 3)
    r = 0.5 * np.sqrt(3.0) * CUBE_SIZE + margin
    return positions, np.full(len(positions), r)

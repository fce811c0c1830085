"""The paper's feature vector (Sec. III-B) from one keypoint measurement per frame; no Zenoh here.

The layout (which entry is what, invalid entries as NaN with ``valid = False``) is part of the
contract: shared/contract/features.py; README.md of this service is the user-facing table.

Velocities are the slope of a least-squares line through the valid samples of the last
``vel_window_s`` seconds, using the measurements' own times, so dropped frames and uneven rates do
not bias them and the window filters the noise (for exactly linear motion the slope is exact).
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from shared.runtime.config import Settings
from services.perception.config import PerceptionConfig
from shared.contract.features import FEATURE_SIZE, GROUP_SLICE, GROUPS, LAYOUT_VERSION, VELOCITY_SLICE
from shared.contract.messages import KEYPOINT_NAMES, Features, HumanKeypoints

TABLE_NORMAL = np.array([0.0, 0.0, 1.0])


@dataclass
class Keypoints:
    """One measurement of the person, world frame, metres; ``None`` marks a keypoint not measured.

    ``t`` is the time the measurement describes (sim time of the sensed state).
    """

    t: float
    palm: np.ndarray | None = None
    elbow: np.ndarray | None = None
    shoulder: np.ndarray | None = None
    head_pos: np.ndarray | None = None
    head_normal: np.ndarray | None = None  # unit vector, the head frame's +x axis
    frame: int = 0
    extra: dict = field(default_factory=dict)

    def message(self) -> HumanKeypoints:
        """The measurement as published on ``perception/human/keypoints`` (not measured: NaN, invalid)."""
        values = {}
        for name in KEYPOINT_NAMES:
            v = getattr(self, name)
            v = None if v is None else np.asarray(v, dtype=np.float64).reshape(3)
            if v is not None and name == "head_normal":
                norm = float(np.linalg.norm(v))
                v = v / norm if 1e-9 < norm < math.inf else None
            values[name] = v if v is not None and np.all(np.isfinite(v)) else None
        valid = np.array([values[n] is not None for n in KEYPOINT_NAMES])
        return HumanKeypoints(t=self.t, frame=self.frame, valid=valid,
                              **{n: np.full(3, np.nan) if v is None else v for n, v in values.items()})


def tilt_down(normal: np.ndarray, tilt_deg: float, up: np.ndarray = TABLE_NORMAL) -> np.ndarray | None:
    """The gaze g: ``normal`` rotated by ``tilt_deg`` towards the table, within the vertical plane
    that contains it. None when that plane is undefined (the normal points straight up or down)."""
    n = np.asarray(normal, dtype=float)
    n = n / np.linalg.norm(n)
    vertical = float(n @ up)
    horizontal = n - vertical * up
    hn = float(np.linalg.norm(horizontal))
    if hn < 1e-9:
        return None
    u = horizontal / hn
    elevation = math.atan2(vertical, hn) - math.radians(tilt_deg)
    return math.cos(elevation) * u + math.sin(elevation) * up


def gaze_table_intersection(h: np.ndarray, g: np.ndarray, n_t: np.ndarray, p: np.ndarray,
                            min_incidence_deg: float = 1.0,
                            max_range_m: float = math.inf) -> np.ndarray | None:
    """psi = h - ((n_t . (h - p)) / (n_t . g)) g, or None when the gaze does not hit the table:
    parallel to it (within ``min_incidence_deg``), pointing away from it, or hitting it farther than
    ``max_range_m`` from h."""
    h, g, n_t, p = (np.asarray(a, dtype=float) for a in (h, g, n_t, p))
    g = g / np.linalg.norm(g)
    n_t = n_t / np.linalg.norm(n_t)
    denom = float(n_t @ g)
    height = float(n_t @ (h - p))  # signed distance of h above the plane
    if abs(denom) < math.sin(math.radians(min_incidence_deg)) or abs(denom) < 1e-12:
        return None
    lam = -height / denom  # distance along g to the plane
    if lam <= 0.0 or lam > max_range_m:
        return None
    return h - (height / denom) * g


class _LineFitVelocity:
    """Velocity of one group: slope of a least-squares line over a time window of valid samples."""

    def __init__(self, window_s: float, min_samples: int) -> None:
        self.window_s, self.min_samples = window_s, min_samples
        self.samples: deque[tuple[float, np.ndarray]] = deque()

    def reset(self) -> None:
        self.samples.clear()

    def update(self, t: float, value: np.ndarray | None) -> np.ndarray | None:
        if value is not None:
            self.samples.append((t, np.asarray(value, dtype=float)))
        while self.samples and self.samples[0][0] < t - self.window_s - 1e-9:
            self.samples.popleft()
        if len(self.samples) < self.min_samples:
            return None
        ts = np.array([s[0] for s in self.samples])
        if ts[-1] - ts[0] < 0.25 * self.window_s:
            return None
        xs = np.stack([s[1] for s in self.samples])
        tc = ts - ts.mean()
        return (tc @ (xs - xs.mean(axis=0))) / float(tc @ tc)


class FeatureExtractor:
    """Turns a stream of `Keypoints` into `Features` messages (one per input frame)."""

    def __init__(self, config: PerceptionConfig, table_z: float = 0.0) -> None:
        self.config = config
        self.table_point = np.array([0.0, 0.0, table_z])
        self._vel = {g: _LineFitVelocity(config.vel_window_s, config.vel_min_samples) for g, _ in GROUPS}
        self._last_t: float | None = None

    @classmethod
    def from_settings(cls, settings: Settings) -> "FeatureExtractor":
        return cls(settings.perception, settings.grid.table_z)

    def reset(self) -> None:
        for v in self._vel.values():
            v.reset()
        self._last_t = None

    def positions(self, kp: Keypoints) -> dict[str, np.ndarray | None]:
        """The position groups of one measurement (psi computed here)."""
        out: dict[str, np.ndarray | None] = {
            "palm": kp.palm, "elbow": kp.elbow, "shoulder": kp.shoulder, "head": kp.head_pos,
            "normal": None, "psi": None,
        }
        if kp.head_normal is not None:
            n = np.asarray(kp.head_normal, dtype=float)
            norm = float(np.linalg.norm(n))
            if norm > 1e-9 and math.isfinite(norm):
                out["normal"] = n / norm
        if out["normal"] is not None and kp.head_pos is not None:
            g = tilt_down(out["normal"], self.config.gaze_tilt_deg)
            if g is not None:
                psi = gaze_table_intersection(kp.head_pos, g, TABLE_NORMAL, self.table_point,
                                              self.config.psi_min_incidence_deg,
                                              self.config.psi_max_range_m)
                out["psi"] = None if psi is None else psi[:2]
        for k, v in out.items():
            if v is not None and not np.all(np.isfinite(v)):
                out[k] = None
        return out

    def step(self, kp: Keypoints, stamp: float | None = None) -> Features:
        """Features of one measurement, stamped with ``stamp`` (default: the measurement's t)."""
        if self._last_t is not None and kp.t < self._last_t:
            self.reset()  # time went back: a new run, the old samples mean nothing
        self._last_t = kp.t
        f = np.full(FEATURE_SIZE, np.nan, dtype=np.float32)
        pos = self.positions(kp)
        for g, _ in GROUPS:
            value = pos[g]
            if value is not None:
                f[GROUP_SLICE[g]] = value
            vel = self._vel[g].update(kp.t, value)
            if vel is not None:
                f[VELOCITY_SLICE[g]] = vel
        return Features(t=kp.t if stamp is None else stamp, f=f, valid=np.isfinite(f),
                        layout=LAYOUT_VERSION, frame=kp.frame)

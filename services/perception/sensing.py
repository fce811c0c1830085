"""Truth-mode sensing: the simulator's skeleton as a depth camera + pose estimator would report it.

Effects, all from `SensingConfig` and seeded: AR(1)-correlated keypoint noise (pose estimators'
errors persist over frames), head-orientation noise as a small random rotation, keypoints that go
missing, whole frames lost, palm and elbow swapped, and a latency (the measurement output at input
time t describes the person at t - latency, to within half an input period: the simulator's
skeletons come on its 2 ms physics grid, 32 or 34 ms apart at 30 Hz, and an exact cut at a 33 ms
latency would find nothing new after every 32 ms interval and lose a third of the frames). No Zenoh
here.
"""
from __future__ import annotations

import math
from collections import deque

import numpy as np
from scipy.spatial.transform import Rotation

from services.perception.features import Keypoints
from services.perception.config import SensingConfig
from shared.contract.messages import HumanSkeleton

_POINTS = ("palm", "elbow", "shoulder", "head_pos")


class SensingModel:
    """`step(skeleton)` -> the noisy, late `Keypoints` available at the skeleton's time, or None."""

    def __init__(self, config: SensingConfig, seed: int | None = None) -> None:
        self.config = config
        self.reset(seed)

    def reset(self, seed: int | None = None) -> None:
        self.rng = np.random.default_rng(self.config.seed if seed is None else seed)
        self._buffer: deque[HumanSkeleton] = deque()
        self._noise = np.zeros((len(_POINTS), 3))
        self._rot_noise = np.zeros(3)
        self._noise_t: float | None = None
        self._input_t: float | None = None
        self.counters = {"lost_frames": 0, "dropped_keypoints": 0, "swaps": 0}

    def _ar1(self, state: np.ndarray, sigma: float, dt: float | None) -> np.ndarray:
        tau = self.config.noise_corr_s
        fresh = self.rng.standard_normal(state.shape) * sigma
        if dt is None or tau <= 0.0:
            return fresh
        rho = math.exp(-max(dt, 0.0) / tau)
        return rho * state + math.sqrt(1.0 - rho * rho) * fresh

    def step(self, sk: HumanSkeleton) -> Keypoints | None:
        if self._buffer and sk.t < self._buffer[-1].t:
            self.reset(None)  # time went back: a new run
        self._buffer.append(sk)
        slack = 0.5 * (sk.t - self._input_t) if self._input_t is not None and sk.t > self._input_t else 0.0
        self._input_t = sk.t
        due = sk.t - self.config.latency_s + slack + 1e-9
        measured = None
        while self._buffer and self._buffer[0].t <= due:
            measured = self._buffer.popleft()
        if measured is None:
            return None  # nothing old enough yet (start-up)
        self._buffer.appendleft(measured)  # may be due again if the next input comes soon
        if self._noise_t is not None and measured.t <= self._noise_t:
            return None  # this measurement was already output
        return self._sense(measured)

    def _sense(self, sk: HumanSkeleton) -> Keypoints | None:
        cfg, rng = self.config, self.rng
        dt = None if self._noise_t is None else sk.t - self._noise_t
        self._noise_t = sk.t
        self._noise = self._ar1(self._noise, cfg.keypoint_noise_m, dt)
        self._rot_noise = self._ar1(self._rot_noise, math.radians(cfg.head_noise_deg), dt)
        if rng.random() < cfg.frame_drop_prob:
            self.counters["lost_frames"] += 1
            return None
        pts = {name: np.asarray(getattr(sk, name), dtype=float) + self._noise[k]
               for k, name in enumerate(_POINTS)}
        rot = Rotation.from_rotvec(self._rot_noise) * Rotation.from_quat(sk.head_quat, scalar_first=True)
        normal: np.ndarray | None = rot.as_matrix()[:, 0]
        if rng.random() < cfg.swap_prob:
            pts["palm"], pts["elbow"] = pts["elbow"], pts["palm"]
            self.counters["swaps"] += 1
        out: dict[str, np.ndarray | None] = dict(pts)
        for name in ("palm", "elbow", "shoulder"):
            if rng.random() < cfg.dropout_prob:
                out[name] = None
                self.counters["dropped_keypoints"] += 1
        if rng.random() < cfg.dropout_prob:  # the face detector fails: no head pose at all
            out["head_pos"], normal = None, None
            self.counters["dropped_keypoints"] += 1
        return Keypoints(t=sk.t, palm=out["palm"], elbow=out["elbow"], shoulder=out["shoulder"],
                         head_pos=out["head_pos"], head_normal=normal)

"""The intent core: feature frames in, heatmaps out, one per frame (no zenoh).

`IntentPredictor.step(features)` rewrites the frame relative to the person's calibrated posture
(`BodyFrame`, body.py, when the checkpoint was trained so) and appends the reach cues (reach.py,
when the checkpoint has them; both through `ModelFrames`, inputs.py), normalises it with the checkpoint's
statistics, advances the model by one frame keeping its hidden state, pushes the raw map into the
weighted history and returns a `Heatmap` stamped with the input's ``t``.

Nothing tells intent where a placement begins (a camera does not know); the hidden state and the
history are reset from what the frames show: while the person rests (once 90 % of the valid palm
positions of the last ``intent.rest_window_s`` lie within ``intent.rest_radius_m`` of their
median), after a gap longer than ``intent.gap_reset_s`` in sim time, and when sim time goes
backwards (a simulator reset; the body calibration is dropped too). Each reset begins a new
*episode* (``Heatmap.episode``, counted from 1): the planner treats the heatmaps of one episode as
one placement. The model is trained on sequences that begin anywhere in a rest and on rests alone
(studies/intent/train.py), so a rest that does not look like one (a hovering, fidgeting hand) is
read as a rest too.

**The rest gate** (`intent.rest_gate`, on by default): no placement is under way while the hand does
not move, whatever the model makes of the pose. While the palm rests by the same test with its own
window and radius (``rest_gate_s``, ``rest_gate_radius_m``; the resets do not clear it) and the median
of its latest three positions is still within that radius of the window's median, the heatmap's
``p_bar`` and ``p_hat`` are 0; ``p`` stays the model's map and ``cell`` the argmax of the weighted
map before the gate (for display). A hand laid on the grid, in the lap, or a look over the table at
rest would otherwise read as a reach's end (on people of a generator the model never saw, p_hat
above gamma in 72 % of the rest frames of a palm laid on the grid: docs/intent-foreign.md). A reach
opens the gate once the palm is ``rest_gate_radius_m`` from where it rested. The radius is tighter
than the reset's (0.07 against 0.10 m; with 2 cm keypoint noise a still palm stays within it): at
0.10 m the slow end of a reach passed for a rest, and 9 % of the core test set's placements lost
their trigger before the release (2.3 % at 0.07 m, 0.8 % without the gate).
A frame that cannot be used (wrong feature size or layout) is skipped and counted, never a crash.
"""
from __future__ import annotations

import logging
from collections import deque
from pathlib import Path

import numpy as np
import torch

from services.intent.checkpoint import Checkpoint, find_checkpoint
from services.intent.inputs import ModelFrames
from services.intent.labels import WeightedPrediction
from services.intent.posterior import CellPosterior
from shared.contract.features import FEATURE_INDEX
from shared.runtime.config import Settings
from shared.contract.messages import Features, Heatmap

log = logging.getLogger("handover.intent.predictor")


class IntentPredictor:
    def __init__(self, settings: Settings, checkpoint: Checkpoint | str | Path | None = None) -> None:
        grid = settings.grid
        if checkpoint is None:
            checkpoint = find_checkpoint(settings.intent.checkpoint, grid.n, grid.m)
        if not isinstance(checkpoint, Checkpoint):
            self.checkpoint_path: str | None = str(checkpoint)
            checkpoint = Checkpoint.load(checkpoint)
        else:
            self.checkpoint_path = None
        if checkpoint.shape != (grid.n, grid.m):
            raise ValueError(f"intent checkpoint is for a {checkpoint.shape[0]}x{checkpoint.shape[1]} grid, "
                             f"the configured grid is {grid.n}x{grid.m}")
        for name in ("cell", "x0", "y_center"):  # the map's cells must be the same places on the table
            have = checkpoint.grid.get(name)
            if have is not None and abs(float(have) - float(getattr(grid, name))) > 1e-6:
                raise ValueError(f"intent checkpoint was trained with grid.{name}={have}, "
                                 f"the configured grid has {getattr(grid, name)}")
        self.ckpt = checkpoint
        self.model = checkpoint.build()
        self.norm = checkpoint.normalizer
        self.gap_reset_s = settings.intent.gap_reset_s
        self.history = WeightedPrediction(settings.intent.history, settings.intent.decay)
        self.state: torch.Tensor | None = None
        self.inputs = ModelFrames(checkpoint.body, checkpoint.cues)
        self.body = self.inputs.body
        self.feature_size = self.norm.feature_size - self.inputs.extra  # what perception sends
        self.episode = 0
        self.last_t: float | None = None
        self.frames = 0  # frames since the last reset
        self.resets = 0
        self.rest_resets = 0
        self.rest_window_s = settings.intent.rest_window_s
        self.rest_radius_m = settings.intent.rest_radius_m
        self._palm: deque[tuple[float, np.ndarray]] = deque()
        self.rest_gate, self.rest_gate_s = settings.intent.rest_gate, settings.intent.rest_gate_s
        self.rest_gate_radius_m = settings.intent.rest_gate_radius_m
        self._still: deque[tuple[float, np.ndarray]] = deque()  # the gate's window: not cleared by resets
        self.gated = 0  # frames whose prediction the gate withheld
        self._palm_index = [FEATURE_INDEX[f"palm.{axis}"] for axis in "xyz"]
        self.skipped = 0
        self._warned: set[str] = set()
        self.posterior = None
        if settings.intent.posterior:
            self.posterior = CellPosterior.of(checkpoint)
            self.tolerance = (settings.planner.tol_x_cells, settings.planner.tol_y_cells)

    def reset(self) -> None:
        self.state = None
        self.history.reset()
        self.frames = 0
        self.resets += 1
        self.episode += 1
        self._palm.clear()

    def _resting(self, msg: Features, window: deque, span: float, latest: bool = False,
                 radius: float | None = None) -> bool:
        """Whether the palm has stayed put for the last ``span`` seconds (noise-tolerant), kept in
        ``window``; ``latest``: and the median of its last three positions is still near the rest."""
        if msg.valid[self._palm_index].all():
            window.append((msg.t, msg.f[self._palm_index].astype(float)))
        while window and msg.t - window[0][0] > span:
            window.popleft()
        # the reset's window must span itself; the gate's spans up to now, a lost frame or a palm not
        # measured for a moment (its latest sample at most half a window old) does not open it
        covered = msg.t - window[0][0] if latest and window and msg.t - window[-1][0] <= 0.5 * span \
            else (window[-1][0] - window[0][0] if window else 0.0)
        if len(window) < 2 or covered < 0.9 * span:
            return False
        points = np.array([p for _, p in window])
        centre = np.median(points, axis=0)
        radius = self.rest_radius_m if radius is None else radius
        # robust to the odd swapped or jumping keypoint: 90 % of the samples near their median
        near = np.linalg.norm(points - centre, axis=1) < radius
        if latest and np.linalg.norm(np.median(points[-3:], axis=0) - centre) >= radius:
            return False  # the hand has set off (one swapped frame does not move the median of three)
        return bool(near.mean() >= 0.9)

    def _skip(self, why: str) -> None:
        self.skipped += 1
        if why not in self._warned:
            self._warned.add(why)
            log.warning("skipping feature frames: %s", why)

    def step(self, msg: Features) -> Heatmap | None:
        """The heatmap answering one feature frame, or None when the frame cannot be used."""
        if msg.f.shape[0] != self.feature_size:
            self._skip(f"feature vector has {msg.f.shape[0]} entries, the model expects {self.feature_size}")
            return None
        if msg.layout != self.ckpt.layout:
            self._skip(f"feature layout {msg.layout}, the model was trained on layout {self.ckpt.layout}")
            return None
        went_back = self.last_t is not None and msg.t < self.last_t  # the body frame forgets the person itself
        if self.last_t is None or went_back or msg.t - self.last_t > self.gap_reset_s:
            self.reset()
        elif self._resting(msg, self._palm, self.rest_window_s):
            self.reset()
            self.rest_resets += 1
        if went_back:
            self._still.clear()
        gate = self.rest_gate and self._resting(msg, self._still, self.rest_gate_s, latest=True,
                                                 radius=self.rest_gate_radius_m)
        self.last_t = msg.t
        f, valid = self.inputs.step(msg.t, msg.f, msg.valid)
        x = torch.from_numpy(self.norm.transform(f, valid))[None]
        with torch.inference_mode():
            p, self.state = self.model.step(x, self.state)
        p = p[0].numpy().astype(np.float32)
        p_bar, p_hat, cell = self.history.push(p)
        self.frames += 1
        if gate:
            self.gated += 1
            p_bar, p_hat = np.zeros_like(p_bar), 0.0
        p_within = None
        if self.posterior is not None:
            mass = self.posterior.within(self.posterior(p_bar)[0], (int(cell[0]), int(cell[1])), self.tolerance)
            p_within = float(np.clip(mass, 0.0, 1.0))
        return Heatmap(t=msg.t, p=p, p_bar=p_bar.astype(np.float32), p_hat=float(np.clip(p_hat, 0.0, 1.0)),
                       cell=[cell[0], cell[1]], episode=self.episode, p_within=p_within)

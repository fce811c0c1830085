"""Labels, loss and weighted prediction of the intent model, exactly as the paper defines them.

- label: a 2D Gaussian around the true cell (std ``s_x``, ``s_y`` in cells), normalised to a maximum
  of 1 over the grid, times the confidence ``c_t = 1 - exp(-5 t / T)`` (t and T counted from the
  moment the hand starts moving; studies/intent/train.py builds them per frame);
- loss: per sequence, sum over t of a weight (``c_t`` on a placement's frames) times the squared
  error summed over the n x m cells (the paper's "sum over x, y of MSE"), averaged over the batch;
- weighted prediction: keep the last h maps, ``w_i = (1 - eps)^i`` (i = 0 newest),
  ``p_bar = (1/h) sum_i w_i p_i`` (a map not yet seen counts as zero), ``p_hat = max(p_bar)``.

No zenoh here: the same code serves training, evaluation, lockstep studies and the service.
"""
from __future__ import annotations

from collections import deque

import numpy as np
import torch


def confidence(t: np.ndarray | float, T: int | float) -> np.ndarray:
    """c_t = 1 - exp(-5 t / T)."""
    return 1.0 - np.exp(-5.0 * np.asarray(t, dtype=np.float64) / float(T))


def gaussian_label(n: int, m: int, mx: float, my: float, s_x: float = 1.0, s_y: float = 1.0) -> np.ndarray:
    """The smoothed label l(x, y) over the n x m grid, normalised so that its maximum is 1."""
    x = np.arange(n, dtype=np.float64)[:, None]
    y = np.arange(m, dtype=np.float64)[None, :]
    l = np.exp(-((x - mx) ** 2) / (2 * s_x**2) - ((y - my) ** 2) / (2 * s_y**2)) / (2 * np.pi * s_x * s_y)
    return l / l.max()


def placement_loss(pred: torch.Tensor, labels: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """The paper's loss, averaged over the batch: per sequence ``sum_t w_t sum_{x,y} (l_t - p_t)^2``.

    pred, labels: float[B, L, n, m] (padded); weights: float[B, L], the paper's c_t on a placement's
    frames, the rest weight on frames without one, 0 on padding (whatever the padding holds)."""
    sq = torch.where(weights[:, :, None, None] > 0, (pred - labels) ** 2, torch.zeros_like(pred))
    return (sq.flatten(2).sum(-1) * weights).sum() / pred.shape[0]


class WeightedPrediction:
    """The last h raw maps and their weighted average p_bar (the paper's weighted predictions)."""

    def __init__(self, history: int, decay: float) -> None:
        if history < 1:
            raise ValueError("history must be >= 1")
        self.h = int(history)
        self.eps = float(decay)
        self.weights = (1.0 - self.eps) ** np.arange(self.h)
        self.maps: deque[np.ndarray] = deque(maxlen=self.h)

    def reset(self) -> None:
        self.maps.clear()

    def push(self, p: np.ndarray) -> tuple[np.ndarray, float, tuple[int, int]]:
        """Add the newest raw map; return (p_bar, p_hat, argmax cell of p_bar)."""
        self.maps.appendleft(np.asarray(p, dtype=np.float64))
        acc = np.zeros_like(self.maps[0])
        for w, pi in zip(self.weights, self.maps):
            acc += w * pi
        p_bar = acc / self.h
        flat = int(np.argmax(p_bar))
        cell = divmod(flat, p_bar.shape[1])
        return p_bar, float(p_bar.flat[flat]), (int(cell[0]), int(cell[1]))

"""Labels, loss and weighted prediction of the intent model, exactly as the paper defines them.

- label: a 2D Gaussian around the true cell (std ``s_x``, ``s_y`` in cells), normalised to a maximum
  of 1 over the grid, times the confidence ``c_t = 1 - exp(-5 t / T)`` (t = frame index from 0,
  T = the trajectory's length in frames);
- loss: per trajectory, sum over t of ``c_t`` times the squared error summed over the n x m cells
  (the paper's "sum over x, y of MSE"), padding frames masked out, averaged over the batch;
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


def trajectory_labels(n: int, m: int, cell: tuple[float, float], length: int,
                      s_x: float = 1.0, s_y: float = 1.0, T: int | None = None) -> np.ndarray:
    """Labels l_t for every frame of one trajectory: float32[length, n, m]."""
    base = gaussian_label(n, m, cell[0], cell[1], s_x, s_y)
    c = confidence(np.arange(length), T if T is not None else length)
    return (c[:, None, None] * base[None]).astype(np.float32)


def sequence_mask(lengths: torch.Tensor, max_len: int) -> torch.Tensor:
    """bool[B, max_len]: True on the real frames of each padded sequence."""
    return torch.arange(max_len, device=lengths.device)[None, :] < lengths[:, None]


def confidence_weights(lengths: torch.Tensor, max_len: int) -> torch.Tensor:
    """c_t per frame of each padded sequence (T = its own length), zero on padding."""
    t = torch.arange(max_len, device=lengths.device, dtype=torch.float32)[None, :]
    c = 1.0 - torch.exp(-5.0 * t / lengths[:, None].to(torch.float32))
    return c * sequence_mask(lengths, max_len)


def placement_loss(pred: torch.Tensor, labels: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
    """The paper's loss averaged over the batch.

    pred, labels: float[B, L, n, m] (padded); lengths: int[B]. Per trajectory
    ``sum_t c_t * sum_{x,y} (l_t - p_t)^2``; padding frames contribute nothing (whatever they hold).
    """
    B, L = pred.shape[:2]
    c = confidence_weights(lengths, L)
    sq = (pred - labels) ** 2
    mask = sequence_mask(lengths, L)
    sq = torch.where(mask[:, :, None, None], sq, torch.zeros_like(sq))
    per_frame = sq.flatten(2).sum(-1)
    return (per_frame * c).sum() / B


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

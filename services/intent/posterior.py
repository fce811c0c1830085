"""The per-cell posterior behind a heatmap, and the probability that its argmax is within tolerance.

The model is trained with a squared error towards the label ``c_t * G_k`` (labels.py: a Gaussian
around the true cell k, maximum 1, times the confidence c_t), so where it is unsure of the cell the
best map it can give is ``c * sum_k pi_k G_k``, with ``pi`` its posterior over the cells. Non-negative
least squares of the map on the n*m Gaussians recovers ``w = c * pi``: ``pi = w / sum(w)`` and
``sum(w)`` its level. The probability that a cell is within the planner's tolerance of the true one is
then the posterior mass inside the tolerance box around it (`CellPosterior.within`).

Unlike the share of the map's own mass in the box (the Gaussian label spreads even a certain map
over neighbouring cells), this is a probability: on the validation sessions the frames' box mass
matches how often the argmax was within tolerance (docs/intent-evaluation.md, "posterior rule").
No zenoh; it costs a small NNLS per map (scipy): the service computes it only with ``intent.posterior``
on (`Heatmap.p_within`, for the planner's posterior trigger); the evaluation always does.
"""
from __future__ import annotations

import numpy as np
from scipy.optimize import nnls

from services.intent.labels import gaussian_label


class CellPosterior:
    def __init__(self, n: int, m: int, s_x: float = 1.0, s_y: float = 1.0) -> None:
        self.shape = (int(n), int(m))
        # column k: the label of cell k, flattened
        self.bases = np.stack([gaussian_label(n, m, i, j, s_x, s_y).ravel() for i in range(n) for j in range(m)], 1)

    def __call__(self, p_bar: np.ndarray) -> tuple[np.ndarray, float]:
        """(posterior over the cells [n, m] summing to 1, or zeros for an empty map; its level sum(w))."""
        w, _ = nnls(self.bases, np.asarray(p_bar, np.float64).ravel())
        level = float(w.sum())
        return (w / level if level > 0 else w).reshape(self.shape), level

    @classmethod
    def of(cls, checkpoint) -> "CellPosterior":
        """The posterior behind a checkpoint's maps: its grid, and the label widths it was trained on."""
        label = checkpoint.label or {}
        return cls(*checkpoint.shape, label.get("s_x", 1.0), label.get("s_y", 1.0))

    @staticmethod
    def within(pi: np.ndarray, cell: tuple[int, int], tol: tuple[int, int]) -> float:
        """The posterior mass inside the tolerance box (|di| <= tol[0], |dj| <= tol[1]) around ``cell``."""
        i, j = cell
        return float(pi[max(0, i - tol[0]): i + tol[0] + 1, max(0, j - tol[1]): j + tol[1] + 1].sum())

"""Traversal queries between grid cells, shared by the planner benchmark and the STOMP test.

A traversal pose sits above each cell (``GoalCache.q["traverse"]``); a query is a pair of distinct
cells whose traversal poses are both collision-free in a given world.
"""
from __future__ import annotations

import numpy as np

from services.planner.collision import World
from services.planner.kinematics import GoalCache


def free_traversal_cells(goals: GoalCache, world: World) -> list[tuple[int, int]]:
    """The cells whose traversal pose is collision-free in ``world``."""
    q = goals.q["traverse"]
    return [(i, j) for i in range(q.shape[0]) for j in range(q.shape[1]) if world.is_valid(q[i, j])]


def traversal_queries(goals: GoalCache, world: World, n: int, seed: int):
    """``n`` random (cell a, cell b, q_a, q_b) traversals between distinct free cells."""
    q = goals.q["traverse"]
    cells = free_traversal_cells(goals, world)
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        a, b = rng.choice(len(cells), 2, replace=False)
        out.append((cells[a], cells[b], q[cells[a]], q[cells[b]]))
    return out

"""Where the overhead camera that detects the cubes is: the simulator places it there, and the
planner keeps a cell in its view while it waits for a cube to be put down (services/planner/ssm.py).

It looks straight down at the grid's centre from `OVERHEAD_HEIGHT_M` above the table.
"""
from __future__ import annotations

import numpy as np

OVERHEAD_HEIGHT_M = 1.2


def overhead_camera_pos(grid) -> np.ndarray:
    """World position of the overhead camera for a `GridConfig`: above the grid's centre."""
    return np.array([grid.x0 + 0.5 * grid.n * grid.cell, grid.y_center, grid.table_z + OVERHEAD_HEIGHT_M])

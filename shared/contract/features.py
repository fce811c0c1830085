"""The feature vector's layout: part of the message contract (`Features.f`, `Features.layout`).

Layout version 1 (``LAYOUT_VERSION``), ``FEATURE_SIZE`` = 34 float32 entries, world (= robot base)
frame, metres, seconds:

====  =================  ====================================================  =========
idx   name               meaning                                               unit
====  =================  ====================================================  =========
0-2   palm.{x,y,z}       palm position                                         m
3-5   elbow.{x,y,z}      elbow position                                        m
6-8   shoulder.{x,y,z}   shoulder position                                     m
9-11  head.{x,y,z}       head position h                                       m
12-14 normal.{x,y,z}     head normal (unit; the head frame's +x axis)          1
15-16 psi.{x,y}          gaze-table intersection (x, y)                        m
17-33 d_<same names>     time derivative of each entry above, same order       unit / s
====  =================  ====================================================  =========

Invalid entries (not measured, occluded, gaze not hitting the table, too few samples for a
velocity) have ``valid[k] = False`` and ``f[k] = NaN``; nothing is ever filled in. Perception
(services/perception/features.py) writes vectors of this layout; intent reads them by these names.
"""
from __future__ import annotations

LAYOUT_VERSION = 1

#: the position groups of the vector, in order, with their sizes
GROUPS: tuple[tuple[str, int], ...] = (
    ("palm", 3), ("elbow", 3), ("shoulder", 3), ("head", 3), ("normal", 3), ("psi", 2),
)
#: the paper's two cues (its ablations): the arm's gesture and the head's gaze; together every group
CUES: dict[str, tuple[str, ...]] = {
    "gesture": ("palm", "elbow", "shoulder"),
    "gaze": ("head", "normal", "psi"),
}
_AXES = "xyz"
POSITION_NAMES: tuple[str, ...] = tuple(f"{g}.{_AXES[k]}" for g, n in GROUPS for k in range(n))
VELOCITY_NAMES: tuple[str, ...] = tuple(f"d_{name}" for name in POSITION_NAMES)
#: every entry's name, index = position in the vector
FEATURE_NAMES: tuple[str, ...] = POSITION_NAMES + VELOCITY_NAMES
FEATURE_INDEX: dict[str, int] = {name: k for k, name in enumerate(FEATURE_NAMES)}
N_POSITION = len(POSITION_NAMES)  # 17
FEATURE_SIZE = len(FEATURE_NAMES)  # 34


def _group_slices() -> dict[str, slice]:
    out, k = {}, 0
    for g, n in GROUPS:
        out[g] = slice(k, k + n)
        k += n
    return out


#: slice of each group's position entries; its velocity is at the same slice + N_POSITION
GROUP_SLICE: dict[str, slice] = _group_slices()
VELOCITY_SLICE: dict[str, slice] = {g: slice(s.start + N_POSITION, s.stop + N_POSITION)
                                    for g, s in GROUP_SLICE.items()}

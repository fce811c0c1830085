"""Who a simulated participant is: `PersonStyle`, drawn per participant seed from documented distributions.

Every field is a parameter of the motion model (person.py evaluates it, placement.py draws each
placement from it); the comment beside a field says its distribution and source. `with_overrides`
validates the ``style`` fields a request may set.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace
from typing import Any

import numpy as np


@dataclass(frozen=True)
class PersonStyle:
    """One participant's style. `draw` documents each distribution."""

    side: str = "right"  # P(right) = 0.9 (about 10 % of adults are left-handed)
    reach_s: float = 1.1  # N(1.1, 0.15) clipped [0.8, 1.5] s: table placements take 0.8-1.5 s
    reach_sd: float = 0.06  # placement-to-placement variation of reach_s (similar speed across trials)
    arc: float = 0.08  # lift of the hand above the straight line, U(0.04, 0.12) m
    lead: float = 0.6  # gaze lead, N(0.6, 0.15) clipped [0.3, 1.0] s (Land et al. 1999)
    lead_sd: float = 0.05  # placement-to-placement variation of the lead (re-clipped to [0.3, 1.0])
    head_yaw_gain: float = 0.69  # N(0.69, 0.06) clipped [0.5, 0.85] (Kim et al. 2010)
    head_pitch_gain: float = 0.25  # N(0.25, 0.08) clipped [0.05, 0.45]: the head follows little downward
    head_pitch_bias_deg: float = 8.0  # U(0, 15): resting downward tilt of the head
    head_move_s: float = 0.32  # U(0.25, 0.40) s: head movement duration
    head_noise_deg: float = 1.5  # U(0.5, 3) deg: slow head jitter amplitude
    seat_dx: float = 0.0  # N(0, 0.03) m: seat offset along x (away from the table is +)
    seat_dy: float = 0.0  # N(0, 0.06) m: seat offset along y
    scatter: float = 0.012  # U(0.005, 0.02) m: sd of the put-down point around the cell centre
    path_noise: float = 0.015  # U(0.005, 0.03) m: sd of the lateral via-point deviation of a reach
    dwell_s: float = 0.25  # U(0.15, 0.35) s: hand rests on the cube before letting go
    withdraw_s: float = 0.9  # N(0.9, 0.1) clipped [0.6, 1.3] s
    p_hesitate: float = 0.12  # U(0.05, 0.20): fraction of placements with a mid-reach pause
    p_change: float = 0.10  # U(0.05, 0.15): fraction of placements with a change of target
    p_distract: float = 0.20  # U(0.10, 0.30): fraction with a distractor fixation before the target
    approach_skew: float = 0.2  # U(0.1, 0.3): time warp that lengthens the final approach (Jeannerod 1984)

    @classmethod
    def draw(cls, seed: int) -> "PersonStyle":
        rng = np.random.default_rng([seed, 0x5E1F])
        u = rng.uniform
        return cls(
            side="right" if u() < 0.9 else "left",
            reach_s=float(np.clip(rng.normal(1.1, 0.15), 0.8, 1.5)),
            arc=float(u(0.04, 0.12)),
            lead=float(np.clip(rng.normal(0.6, 0.15), 0.3, 1.0)),
            head_yaw_gain=float(np.clip(rng.normal(0.69, 0.06), 0.5, 0.85)),
            head_pitch_gain=float(np.clip(rng.normal(0.25, 0.08), 0.05, 0.45)),
            head_pitch_bias_deg=float(u(0.0, 15.0)),
            head_move_s=float(u(0.25, 0.40)),
            head_noise_deg=float(u(0.5, 3.0)),
            seat_dx=float(rng.normal(0.0, 0.03)),
            seat_dy=float(rng.normal(0.0, 0.06)),
            scatter=float(u(0.005, 0.02)),
            path_noise=float(u(0.005, 0.03)),
            dwell_s=float(u(0.15, 0.35)),
            withdraw_s=float(np.clip(rng.normal(0.9, 0.1), 0.6, 1.3)),
            p_hesitate=float(u(0.05, 0.20)),
            p_change=float(u(0.05, 0.15)),
            p_distract=float(u(0.10, 0.30)),
            approach_skew=float(u(0.1, 0.3)),
        )

    def with_overrides(self, overrides: dict[str, Any]) -> "PersonStyle":
        """A copy with some fields replaced; unknown names or wrong types raise ValueError."""
        names = {f.name: f for f in fields(self)}
        clean: dict[str, Any] = {}
        for k, v in overrides.items():
            if k not in names:
                raise ValueError(f"unknown style field {k!r}")
            if k == "side":
                if v not in ("right", "left"):
                    raise ValueError("style.side must be 'right' or 'left'")
                clean[k] = v
            else:
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                    raise ValueError(f"style.{k} must be a finite number")
                clean[k] = float(v)
                if k.startswith("p_") and not 0.0 <= v <= 1.0:
                    raise ValueError(f"style.{k} is a probability")
                if k in ("reach_s", "withdraw_s", "lead", "head_move_s") and v <= 0:
                    raise ValueError(f"style.{k} must be positive")
        return replace(self, **clean)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

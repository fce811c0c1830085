"""Who a simulated participant is: `PersonStyle`, drawn per participant seed from documented distributions.

Every field is a parameter of the motion model (person.py and rest.py evaluate it, placement.py
draws each placement from it); the comment beside a field says its distribution and source or
reason (README.md, "The simulated person", has the same as a table). Each dimension draws from its
own random stream of the seed, so restricting one (say ``p_left=0.5``) leaves the others as they were.

`draw(seed, ...)` takes the population's parameters as keywords (``p_left``, ``rest_weights``,
``p_skewed``) and may restrict a draw to, or away from, families (``within={"rest": "lap"}``,
``outside={"stature": "short"}``); `families()` labels a participant for held-out evaluation.
`with_overrides` validates the ``style`` fields a request may set.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace
from typing import Any

import numpy as np

from services.robot_sim import anthropometry as anthro

RESTS = ("table", "hover", "hover_grid", "grid", "lap", "holding")
PROFILES = ("minjerk", "skewed")
#: no published frequencies; every realistic style is common. "hover_grid" and "grid" are 0 by
#: default: the simulated person rests until the next placement, and a hand over the grid keeps the
#: robot from grasping the near cells for as long as it rests (the planner keeps its margin); ask for them.
REST_WEIGHTS = {"table": 0.40, "hover": 0.20, "hover_grid": 0.0, "grid": 0.0, "lap": 0.15, "holding": 0.25}
P_LEFT = 0.10  # about 10 % of adults are left-handed (Papadatou-Pastou et al. 2020)
P_SKEWED = 0.35  # share of participants whose reaches peak early (a stated choice: a sizeable minority)
EYES_GAIN = 0.5  # head yaw gain below which a participant moves mainly the eyes ("eyes" family)
FAMILIES = {"stature": ("short", "mid", "tall"), "side": ("right", "left"), "rest": RESTS,
            "reach": PROFILES, "gaze": ("eyes", "head")}
_CHOICES = {"side": ("right", "left"), "rest": RESTS, "profile": PROFILES}
_POSITIVE = {"stature", "upper_arm", "forearm", "spine", "neck", "shoulder_half_width", "reach_s",
             "withdraw_s", "lead", "head_move_s"}
_BODY = ("upper_arm", "forearm", "spine", "neck", "shoulder_half_width")
_RANGES = {"stature": (1.0, 2.3), "approach_skew": (0.0, 0.9), "skew_power": (1.0, 3.0), "fidget_amp": (0.0, 0.15),
           "fidget_rate": (0.0, 60.0), "drift": (0.0, 0.05), "rest_height": (0.0, 0.3), "grid_inset": (0.0, 0.2), "head_yaw_gain": (0.0, 1.0)}
_NON_NEGATIVE = {"reach_sd", "lead_sd", "arc", "path_noise", "scatter", "dwell_s", "head_move_s", "head_noise_deg",
                 "head_pitch_gain"}


def _bounds(name: str) -> tuple[float | None, float | None, bool]:
    """(low, high, low excluded) of a numeric style field's override; None: unbounded."""
    if name.startswith("p_"):
        return 0.0, 1.0, False
    if name in _RANGES:
        lo, hi = _RANGES[name]
        return lo, hi, False
    if name in _POSITIVE:
        return 0.0, None, True
    if name in _NON_NEGATIVE:
        return 0.0, None, False
    return None, None, False


def overrides_json_schema() -> dict[str, Any]:
    """The JSON Schema of the overrides `PersonStyle.with_overrides` takes (the control API documents it)."""
    props: dict[str, Any] = {}
    for f in fields(PersonStyle):
        if f.name in _CHOICES:
            props[f.name] = {"enum": list(_CHOICES[f.name])}
            continue
        lo, hi, lo_open = _bounds(f.name)
        prop: dict[str, Any] = {"type": "number"}
        if lo is not None:
            prop["exclusiveMinimum" if lo_open else "minimum"] = lo
        if hi is not None:
            prop["maximum"] = hi
        props[f.name] = prop
    return {"type": "object", "properties": props, "additionalProperties": False}


@dataclass(frozen=True)
class PersonStyle:
    """One participant's style. `draw` documents each distribution."""

    # body (anthropometry.py): stature, segment lengths = Winter's ratios x N(1, 0.04)
    stature: float = 1.70  # m, 50/50 mixture N(1.76, 0.07) men / N(1.63, 0.065) women, in [1.50, 1.92]
    upper_arm: float = 0.316  # shoulder to elbow, 0.186 H
    forearm: float = 0.321  # elbow to palm centre, 0.189 H
    spine: float = 0.490  # hip to the shoulder line, 0.288 H
    neck: float = 0.199  # shoulder line to the head centre, 0.117 H
    shoulder_half_width: float = 0.179  # 0.105 H
    hip_below_table: float = 0.20  # N(0.20, 0.025) clipped [0.14, 0.26] m: chairs 0.42-0.50 m, tables 0.72-0.76 m
    lean_deg: float = 8.0  # N(8, 4) clipped [0, 18] deg: baseline forward lean of the torso
    seat_dx: float = 0.0  # N(0, 0.05) clipped [-0.06, 0.14] m: seat offset along x (away from the table is +)
    seat_dy: float = 0.0  # N(0, 0.06) clipped [-0.12, 0.12] m: seat offset along y
    side: str = "right"  # P(left) = p_left, 0.1 by default
    # rest (rest.py)
    rest: str = "table"  # one of RESTS, P = rest_weights
    rest_height: float = 0.10  # U(0.05, 0.15) m: how far above the table a hovering hand is held
    grid_inset: float = 0.08  # U(0.03, 0.15) m: how far inside the grid's near edge a palm laid on the grid rests
    drift: float = 0.01  # U(0.003, 0.02) m: slow drift of an unsupported resting hand (hover, hover_grid, holding)
    fidget_rate: float = 2.0  # U(0, 6) per minute: small adjustments of the resting hand
    fidget_amp: float = 0.06  # U(0.02, 0.10) m: the most a fidget moves the palm
    # reach (placement.py, person.py)
    profile: str = "minjerk"  # P(skewed) = p_skewed
    reach_s: float = 1.1  # N(1.15, 0.25) clipped [0.7, 1.8] s: careful to quick placements
    reach_sd: float = 0.06  # U(0.03, 0.12) s: placement-to-placement variation (re-clipped to [0.6, 2.0])
    approach_skew: float = 0.2  # U(0.1, 0.3): "minjerk" time warp that lengthens the final approach (Jeannerod 1984)
    skew_power: float = 1.5  # U(1.25, 1.7): "skewed" warp 1 - (1 - tau)^k, speed peak at ~30-40 % of the reach
    arc: float = 0.08  # U(0.03, 0.14) m: lift of the hand above the straight line
    path_noise: float = 0.015  # U(0.005, 0.04) m: sd of the lateral via-point deviation of a reach
    scatter: float = 0.012  # U(0.005, 0.02) m: sd of the put-down point around the cell centre
    dwell_s: float = 0.25  # U(0.15, 0.35) s: hand rests on the cube before letting go
    withdraw_s: float = 0.9  # N(0.9, 0.15) clipped [0.6, 1.4] s
    p_hesitate: float = 0.12  # U(0.05, 0.20): fraction of placements with a mid-reach pause
    p_change: float = 0.10  # U(0.05, 0.15): fraction of placements with a change of target
    p_distract: float = 0.20  # U(0.10, 0.30): fraction with a distractor fixation before the target
    # head and gaze (person.py, placement.py)
    lead: float = 0.6  # gaze lead, N(0.55, 0.2) clipped [0.1, 1.0] s (Land et al. 1999; Johansson et al. 2001)
    lead_sd: float = 0.05  # U(0.02, 0.1) s: placement-to-placement variation of the lead (re-clipped)
    head_yaw_gain: float = 0.69  # N(0.62, 0.14) clipped [0.3, 0.9]: share of the gaze yaw the head turns (Kim et al. 2010)
    head_pitch_gain: float = 0.25  # N(0.25, 0.1) clipped [0.05, 0.5]: the head follows little downward
    head_pitch_bias_deg: float = 8.0  # U(0, 15): resting downward tilt of the head
    head_move_s: float = 0.32  # U(0.25, 0.40) s: head movement duration
    head_noise_deg: float = 1.5  # U(0.5, 3) deg: slow head jitter amplitude
    p_glance_robot: float = 0.2  # U(0.05, 0.4): fraction of placements with a glance at the robot
    p_glance_away: float = 0.1  # U(0.0, 0.25): fraction with a glance away (aside or at the other hand)

    @classmethod
    def draw(cls, seed: int, *, p_left: float = P_LEFT, rest_weights: dict[str, float] | None = None,
             p_skewed: float = P_SKEWED, within: dict[str, Any] | None = None,
             outside: dict[str, Any] | None = None) -> "PersonStyle":
        """Participant ``seed`` of the population with these parameters.

        ``within`` / ``outside`` map a family name (`FAMILIES`) to a label or a list of labels: the
        draw keeps only (``within``) or avoids (``outside``) them, e.g. ``within={"rest": "lap"}``
        or ``outside={"stature": ["short", "tall"]}``; the other dimensions draw as usual.
        """
        allowed = _allowed(within, outside)
        weights = dict(REST_WEIGHTS if rest_weights is None else rest_weights)
        if set(weights) - set(RESTS):
            raise ValueError(f"unknown rest styles {sorted(set(weights) - set(RESTS))}")

        def stream(k):
            return np.random.default_rng([seed, 0x5E1F, k])

        body_rng = stream(1)
        stature = anthro.draw_stature(body_rng, allowed["stature"])
        body = anthro.draw_segments(body_rng, stature)
        r = stream(2)
        side = _pick(stream(3), {"left": p_left, "right": 1.0 - p_left}, allowed["side"], "side")
        rest = _pick(stream(4), weights, allowed["rest"], "rest")
        profile = _pick(stream(5), {"skewed": p_skewed, "minjerk": 1.0 - p_skewed}, allowed["reach"], "reach")
        g = stream(6)
        for _ in range(10000):
            gain = float(np.clip(g.normal(0.62, 0.14), 0.3, 0.9))
            if allowed["gaze"] is None or ("eyes" if gain < EYES_GAIN else "head") in allowed["gaze"]:
                break
        u = r.uniform
        # a later dimension draws from a stream of its own, so the earlier ones stay as they were
        grid_inset = float(stream(7).uniform(0.03, 0.15))
        return cls(
            stature=stature, **body,
            hip_below_table=float(np.clip(r.normal(0.20, 0.025), 0.14, 0.26)),
            lean_deg=float(np.clip(r.normal(8.0, 4.0), 0.0, 18.0)),
            seat_dx=float(np.clip(r.normal(0.0, 0.05), -0.06, 0.14)),
            seat_dy=float(np.clip(r.normal(0.0, 0.06), -0.12, 0.12)),
            side=side, rest=rest,
            rest_height=float(u(0.05, 0.15)), grid_inset=grid_inset, drift=float(u(0.003, 0.02)),
            fidget_rate=float(u(0.0, 6.0)), fidget_amp=float(u(0.02, 0.10)),
            profile=profile,
            reach_s=float(np.clip(r.normal(1.15, 0.25), 0.7, 1.8)), reach_sd=float(u(0.03, 0.12)),
            approach_skew=float(u(0.1, 0.3)), skew_power=float(u(1.25, 1.7)),
            arc=float(u(0.03, 0.14)), path_noise=float(u(0.005, 0.04)), scatter=float(u(0.005, 0.02)),
            dwell_s=float(u(0.15, 0.35)), withdraw_s=float(np.clip(r.normal(0.9, 0.15), 0.6, 1.4)),
            p_hesitate=float(u(0.05, 0.20)), p_change=float(u(0.05, 0.15)), p_distract=float(u(0.10, 0.30)),
            lead=float(np.clip(g.normal(0.55, 0.2), 0.1, 1.0)), lead_sd=float(g.uniform(0.02, 0.1)),
            head_yaw_gain=gain, head_pitch_gain=float(np.clip(g.normal(0.25, 0.1), 0.05, 0.5)),
            head_pitch_bias_deg=float(g.uniform(0.0, 15.0)), head_move_s=float(g.uniform(0.25, 0.40)),
            head_noise_deg=float(g.uniform(0.5, 3.0)), p_glance_robot=float(g.uniform(0.05, 0.4)),
            p_glance_away=float(g.uniform(0.0, 0.25)),
        )

    def families(self) -> dict[str, str]:
        """Labels for held-out evaluation: stature (short < 10th percentile < mid < 90th < tall),
        side, rest, reach (the profile) and gaze ("eyes": head yaw gain < 0.5, else "head")."""
        return {"stature": anthro.stature_family(self.stature), "side": self.side, "rest": self.rest,
                "reach": self.profile, "gaze": "eyes" if self.head_yaw_gain < EYES_GAIN else "head"}

    def with_overrides(self, overrides: dict[str, Any]) -> "PersonStyle":
        """A copy with some fields replaced; unknown names or wrong values raise ValueError.

        Overriding ``stature`` alone scales the segment lengths with it (those also given win).
        """
        names = {f.name for f in fields(self)}
        clean: dict[str, Any] = {}
        for k, v in overrides.items():
            if k not in names:
                raise ValueError(f"unknown style field {k!r} (known: {', '.join(sorted(names))})")
            if k in _CHOICES:
                if v not in _CHOICES[k]:
                    raise ValueError(f"style.{k} must be one of {', '.join(map(repr, _CHOICES[k]))}, not {v!r}")
                clean[k] = v
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"style.{k} must be a finite number, not {v!r}")
            v = float(v)
            lo, hi, lo_open = _bounds(k)
            if k.startswith("p_") and not lo <= v <= hi:
                raise ValueError(f"style.{k} is a probability in [0, 1], not {v}")
            if lo_open and v <= lo:
                raise ValueError(f"style.{k} must be positive, not {v}")
            if hi is not None and not lo <= v <= hi:
                raise ValueError(f"style.{k} must lie in [{lo}, {hi}], not {v}")
            if lo is not None and v < lo:
                raise ValueError(f"style.{k} must not be negative, not {v}")
            clean[k] = v
        if "stature" in clean:
            scale = clean["stature"] / self.stature
            for k in _BODY:
                clean.setdefault(k, getattr(self, k) * scale)
        return replace(self, **clean)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _allowed(within: dict[str, Any] | None, outside: dict[str, Any] | None) -> dict[str, frozenset[str] | None]:
    allowed: dict[str, frozenset[str] | None] = {k: None for k in FAMILIES}
    for mode, spec in (("within", within or {}), ("outside", outside or {})):
        for fam, labels in spec.items():
            if fam not in FAMILIES:
                raise ValueError(f"unknown family {fam!r} (known: {', '.join(FAMILIES)})")
            labels = {labels} if isinstance(labels, str) else set(labels)
            if labels - set(FAMILIES[fam]):
                raise ValueError(f"family {fam!r} has no labels {sorted(labels - set(FAMILIES[fam]))}")
            keep = labels if mode == "within" else set(FAMILIES[fam]) - labels
            prev = allowed[fam]
            allowed[fam] = frozenset(keep if prev is None else prev & keep)
            if not allowed[fam]:
                raise ValueError(f"within/outside leave no {fam!r} label to draw")
    return allowed


def _pick(rng: np.random.Generator, weights: dict[str, float], allowed: frozenset[str] | None, fam: str) -> str:
    """A label drawn with ``weights``, restricted to ``allowed`` (renormalised)."""
    labels = [k for k in weights if allowed is None or k in allowed]
    extra = [k for k in (allowed or ()) if k not in weights]
    labels += sorted(extra)
    w = np.array([max(float(weights.get(k, 0.0)), 0.0) for k in labels])
    if w.sum() <= 0:  # a family asked for with zero weight: uniform over the allowed labels
        w = np.ones(len(labels))
    u = rng.uniform() * w.sum()
    return labels[min(int(np.searchsorted(np.cumsum(w), u, side="right")), len(labels) - 1)]

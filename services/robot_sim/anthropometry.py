"""Body sizes of simulated participants: stature and the segment lengths that follow from it.

Stature is a 50/50 mixture of adult men N(1.76, 0.07) m and women N(1.63, 0.065) m (NCD Risk Factor
Collaboration 2016, high-income Western countries), truncated to [1.50, 1.92] m (about the women's
2nd to the men's 98th percentile). Segment lengths are fractions of stature after Drillis &
Contini (1966) as tabulated by Winter (2009, Fig. 4.1), each times an individual factor
N(1, 0.04) clipped [0.92, 1.08] (segment-to-stature ratios vary by a few per cent between people):

- upper arm (shoulder to elbow) 0.186 H;
- forearm to the palm centre: forearm 0.146 H plus 0.4 of the hand's 0.108 H (the palm centre lies
  about 0.4 of the hand length beyond the wrist) = 0.189 H;
- hip (greater trochanter, 0.530 H) to the shoulder line (0.818 H): 0.288 H;
- shoulder line to the head centre (midway between chin 0.870 H and crown 1.0 H): 0.117 H;
- shoulder-joint half-width: half of the 0.259 H biacromial breadth less ~0.025 H for the joint
  centre lying inside the acromion: 0.105 H.

`stature_quantile` inverts the truncated mixture's CDF, so the population's percentiles (and the
"short"/"tall" families) follow from these parameters rather than from guesses.
"""
from __future__ import annotations

import math

import numpy as np

STATURE_SEXES = ((1.76, 0.07), (1.63, 0.065))  # (mean, sd) m: men, women; equal weights
STATURE_RANGE = (1.50, 1.92)
UPPER_ARM_RATIO = 0.186
FOREARM_RATIO = 0.146 + 0.4 * 0.108
SPINE_RATIO = 0.818 - 0.530
NECK_RATIO = 0.935 - 0.818
SHOULDER_HALF_WIDTH_RATIO = 0.105
INDIVIDUAL_SD = 0.04
INDIVIDUAL_CLIP = (0.92, 1.08)
SHORT_QUANTILE, TALL_QUANTILE = 0.10, 0.90


def _mixture_cdf(h: float) -> float:
    return sum(0.5 * (1.0 + math.erf((h - m) / (s * math.sqrt(2.0)))) for m, s in STATURE_SEXES) / len(STATURE_SEXES)


def stature_cdf(h: float) -> float:
    """P(stature <= h) in the truncated population."""
    lo, hi = STATURE_RANGE
    a, b = _mixture_cdf(lo), _mixture_cdf(hi)
    return min(1.0, max(0.0, (_mixture_cdf(h) - a) / (b - a)))


def stature_quantile(q: float) -> float:
    """The stature below which a fraction ``q`` of the population lies (bisection on the CDF)."""
    lo, hi = STATURE_RANGE
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if stature_cdf(mid) < q else (lo, mid)
    return 0.5 * (lo + hi)


SHORT_BELOW = stature_quantile(SHORT_QUANTILE)
TALL_ABOVE = stature_quantile(TALL_QUANTILE)


def stature_family(h: float) -> str:
    return "short" if h < SHORT_BELOW else "tall" if h > TALL_ABOVE else "mid"


def draw_stature(rng: np.random.Generator, families: frozenset[str] | None = None) -> float:
    """One stature from the truncated mixture, optionally only from the given stature families."""
    lo, hi = STATURE_RANGE
    for _ in range(10000):
        mean, sd = STATURE_SEXES[int(rng.integers(0, len(STATURE_SEXES)))]
        h = float(rng.normal(mean, sd))
        if lo <= h <= hi and (families is None or stature_family(h) in families):
            return h
    raise ValueError(f"no stature in families {sorted(families or [])}")


def draw_segments(rng: np.random.Generator, stature: float) -> dict[str, float]:
    """Segment lengths (m) of one body of ``stature``, each with its own individual factor."""
    def seg(ratio):
        return float(ratio * stature * np.clip(rng.normal(1.0, INDIVIDUAL_SD), *INDIVIDUAL_CLIP))

    return {"upper_arm": seg(UPPER_ARM_RATIO), "forearm": seg(FOREARM_RATIO), "spine": seg(SPINE_RATIO),
            "neck": seg(NECK_RATIO), "shoulder_half_width": seg(SHOULDER_HALF_WIDTH_RATIO)}

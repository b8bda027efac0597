"""A consensus start for docking: the 3-point subset whose transform most points agree with.

One blunder among the docking points (the probe on the wrong mark, two IDs swapped) pulls a
least-squares start everywhere, and every reweighting that begins there can lock onto the
wrong answer. A transform from three good points, on the other hand, predicts every other
good point within its tolerance. So every 3-point subset (or, beyond
:data:`EXHAUSTIVE_SUBSETS`, a random sample from a seeded generator) is fitted in closed
form and scored by the number of points it explains; ties go to the smaller sum of squared
standardized residuals of those points.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
from scipy import stats

from core.errors import GeometryError
from core.geometry.rotations import fit_similarity
from core.instruments.array import geometry_ratios

#: Up to this many 3-point subsets all are scored; beyond it a random sample of this size.
EXHAUSTIVE_SUBSETS = 2000

#: Seed of the sample's generator when none is given: a docking is re-solved to the digit.
DEFAULT_SEED = 17


@dataclass(frozen=True, eq=False)
class Consensus:
    """The best subset's verdict on every point.

    Attributes:
        inliers: (N,) True for the points the subset's transform explains.
        subset: indices of the three points.
        rotation, translation, scale: the subset's closed-form transform.
        subsets_scored: how many subsets were scored.
    """

    inliers: np.ndarray
    subset: tuple[int, int, int]
    rotation: np.ndarray
    translation: np.ndarray
    scale: float
    subsets_scored: int


def point_tolerance(cov_target: np.ndarray, cov_source: np.ndarray, alpha: float) -> np.ndarray:
    """(N,) mm: the length a point's discrepancy stays within with probability 1 − α if the
    point is right — √(χ²₃ quantile) times its RMS spread (both sides' covariances)."""
    spread = np.sqrt(
        np.trace(cov_target, axis1=1, axis2=2) + np.trace(cov_source, axis1=1, axis2=2)
    )
    # The transform from three points adds its own error: allow twice the point spread.
    return 2.0 * math.sqrt(stats.chi2.isf(alpha, 3) / 3.0) * spread


def consensus(
    x: np.ndarray,
    y: np.ndarray,
    tolerance: np.ndarray,
    *,
    scale_free: bool,
    scale_value: float = 1.0,
    rng: np.random.Generator | int | None = None,
) -> Consensus | None:
    """The consensus of source points x (N, 3) and target points y (N, 3) within
    ``tolerance`` (N,) mm; None when no subset spans a triangle."""
    n = len(x)
    total = math.comb(n, 3)
    if total <= EXHAUSTIVE_SUBSETS:
        subsets = itertools.combinations(range(n), 3)
        count = total
    else:
        generator = np.random.default_rng(DEFAULT_SEED if rng is None else rng)
        subsets = (
            tuple(sorted(generator.choice(n, 3, replace=False))) for _ in range(EXHAUSTIVE_SUBSETS)
        )
        count = EXHAUSTIVE_SUBSETS
    best = None
    best_key = None
    for subset in subsets:
        idx = list(subset)
        if geometry_ratios(x[idx])[0] < 1e-3 or geometry_ratios(y[idx])[0] < 1e-3:
            continue  # a thin triangle fixes no rotation
        try:
            if scale_free:
                R, t, s = fit_similarity(x[idx], y[idx], with_scale=True)
            else:
                R, t, _ = fit_similarity(scale_value * x[idx], y[idx], with_scale=False)
                s = scale_value
        except GeometryError:
            continue
        if not s > 0:
            continue
        lengths = np.linalg.norm(y - t - s * (x @ R.T), axis=1)
        inliers = lengths <= tolerance
        key = (int(inliers.sum()), -float(np.sum((lengths[inliers] / tolerance[inliers]) ** 2)))
        if best_key is None or key > best_key:
            best_key = key
            best = Consensus(inliers, tuple(subset), R, t, float(s), count)
    return best

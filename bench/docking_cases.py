"""Docking scenes with blunders for the benchmark, generated from the seed-000 site
transform (000 Table 5) with random control-point layouts.

A site has 6–10 control points over ±12 m around the transmitter; the measured
(transmitter-frame) points carry σ = 0.5 mm, the total-station points σ = 1 mm. Kinds:

* ``blunder_<size>``: one measured point taken on a wrong mark ``size`` mm away;
* ``swap``: the IDs of two measured points exchanged;
* ``wrong_id``: one measured point named after another control point of the file, which
  was not otherwise measured (its own control point stays in the file, unmeasured).
"""

from __future__ import annotations

import numpy as np

from core.docking.control_points import ControlPointSet
from core.scenes.seed000 import seed000_site_from_tx

SOURCE_SIGMA = 0.5
TARGET_SIGMA = 1.0
BLUNDER_SIZES_MM = (300.0, 1000.0, 4000.0)
KINDS = (*(f"blunder_{int(s)}" for s in BLUNDER_SIZES_MM), "swap", "wrong_id")


def _layout(rng, n):
    x = rng.uniform(-12000.0, 12000.0, (n, 3))
    x[:, 2] = rng.uniform(-1500.0, 2500.0, n)
    return x


def scene(kind: str, rng: np.random.Generator):
    """``(measured, control, truth, blundered)``: the measured points (tx frame) and the
    control points (site frame) as :class:`ControlPointSet`, the true ``site_from_tx``,
    and the names of the measured points that are wrong."""
    truth = seed000_site_from_tx()
    n = int(rng.integers(6, 11))
    x_true = _layout(rng, n + 1)  # one more mark in the file than measured
    ids = [str(k + 1) for k in range(n + 1)]
    site = truth.apply(x_true) + rng.normal(scale=TARGET_SIGMA, size=x_true.shape)
    measured = x_true[:n] + rng.normal(scale=SOURCE_SIGMA, size=(n, 3))
    measured_ids = ids[:n]
    wrong: list[str] = []
    k = int(rng.integers(n))
    if kind.startswith("blunder_"):
        size = float(kind.split("_")[1])
        direction = rng.normal(size=3)
        direction[2] *= 0.2
        measured[k] += size * direction / np.linalg.norm(direction)
        wrong = [measured_ids[k]]
    elif kind == "swap":
        j = int((k + 1 + rng.integers(n - 1)) % n)
        measured_ids[k], measured_ids[j] = measured_ids[j], measured_ids[k]
        wrong = [measured_ids[k], measured_ids[j]]
    elif kind == "wrong_id":
        # Measured on mark n + 1 (the file's extra point) but named as point k.
        measured[k] = x_true[n] + rng.normal(scale=SOURCE_SIGMA, size=3)
        wrong = [measured_ids[k]]
    elif kind != "clean":
        raise ValueError(kind)
    source = ControlPointSet(
        tuple(measured_ids), measured, frame="tx", covariance=_cov(n, SOURCE_SIGMA)
    )
    control = ControlPointSet(tuple(ids), site, frame="site", covariance=_cov(n + 1, TARGET_SIGMA))
    return source, control, truth, wrong


def _cov(n, sigma):
    return np.tile(np.eye(3) * sigma**2, (n, 1, 1))

"""Hard resection scenes for the benchmark: generated here from the seed-000 transmitter and
array with random poses, independently of the solver's own starts.

* ``far``: the array 30 m away, every receiver seeing both fans;
* ``fan_limit``: the array near fan 1's elevation limit, some receivers seeing fan 2 only
  (at least three see both);
* ``gross``: the seed-000 distance (~10 m) with one angle off by ``GROSS_RAD``.
"""

from __future__ import annotations

import numpy as np

from core.scenes.seed000 import Pose, seed000_array, seed000_transmitter

SIGMA = 1e-5
GROSS_RAD = 2e-3
CLASSES = ("far", "fan_limit", "gross")


def _random_rotation(rng) -> np.ndarray:
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def _pose(rng, distance, elevation_deg) -> Pose:
    azimuth = rng.uniform(-np.pi, np.pi)
    elevation = np.radians(rng.uniform(*elevation_deg))
    horizontal = np.cos(elevation)
    direction = np.array(
        [horizontal * np.cos(azimuth), horizontal * np.sin(azimuth), np.sin(elevation)]
    )
    return Pose(_random_rotation(rng), distance * direction)


def scene(kind: str, rng: np.random.Generator):
    """(pose, angles) of one scene of ``kind``; angles (6, 2) with noise ``SIGMA``."""
    tx, array = seed000_transmitter(), seed000_array()
    while True:
        if kind == "far":
            pose = _pose(rng, rng.uniform(28e3, 32e3), (-10.0, 10.0))
        elif kind == "fan_limit":
            pose = _pose(rng, rng.uniform(1.5e3, 4e3), (15.0, 35.0))
        elif kind == "gross":
            pose = _pose(rng, rng.uniform(8e3, 12e3), (-15.0, 15.0))
        else:
            raise ValueError(kind)
        true = tx.predict_angles(pose.apply(array.positions), unreachable="nan")
        seen = np.isfinite(true)
        full = seen.all(axis=1)
        if kind == "fan_limit":
            single = seen.any(axis=1) & ~full
            if full.sum() < 3 or not single.any():
                continue
        elif not full.all():
            continue
        angles = true + rng.normal(scale=SIGMA, size=true.shape)
        if kind == "gross":
            k, j = rng.integers(6), rng.integers(2)
            angles[k, j] += GROSS_RAD * rng.choice([-1.0, 1.0])
        return pose, np.mod(angles, 2 * np.pi)

"""Maps of predicted point uncertainty over a plane or a box of a working volume (001 Figs
8–9), for heat maps in the planner.

A :class:`MapGrid` holds the points and their axes; values are indexed like the axes,
``values[i, j]`` at ``(axes[0][i], axes[1][j])`` (``numpy.meshgrid(..., indexing="ij")``,
which is also pyqtgraph's ``ImageItem`` order: first index along x). A map is pure
covariance propagation (:mod:`core.uncertainty.points`), so a 100 × 100 map takes a
fraction of a second (``bench/bench_uncertainty.py``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from core.errors import InputError
from core.uncertainty.coverage import PROBABILITY, mean_radial_error, radial_quantile
from core.uncertainty.points import PointPrediction, predict_network, predict_resection


def _axis(values, name) -> np.ndarray:
    a = np.asarray(values, dtype=float).ravel()
    if a.size == 0 or not np.all(np.isfinite(a)):
        raise InputError(f"The {name} axis of a map must be a non-empty list of finite mm.")
    return a


#: A map of more points than this is refused: it would take minutes and hundreds of MB.
MAX_MAP_POINTS = 1_000_000


def axis_values(start: float, stop: float, step: float, name: str = "x") -> np.ndarray:
    """Grid values (mm) from ``start`` to ``stop`` in steps of about ``step`` (mm): evenly
    spaced, both ends included, the step shortened so that it divides the span."""
    values = [float(v) for v in (start, stop, step)]
    if not all(np.isfinite(v) for v in values):
        raise InputError(f"The {name} extent and step of the map must be finite lengths.")
    start, stop, step = values
    if step <= 0:
        raise InputError(f"The grid step must be positive; got {step:g} mm.")
    if stop < start:
        raise InputError(
            f"The {name} extent runs backwards ({start / 1000:g} m to {stop / 1000:g} m).",
            "Give the smaller value first.",
        )
    count = int(np.ceil((stop - start) / step - 1e-9)) + 1
    if count > MAX_MAP_POINTS:
        raise InputError(f"{count:,} grid values along {name} are far too many; use a larger step.")
    return np.linspace(start, stop, count) if count > 1 else np.array([start])


def check_size(shape) -> int:
    """The number of grid points, refused beyond :data:`MAX_MAP_POINTS` with what to do."""
    n = int(np.prod(shape))
    if n > MAX_MAP_POINTS:
        raise InputError(
            f"The map would have {n:,} points; at most {MAX_MAP_POINTS:,} can be computed.",
            "Use a larger grid step or a smaller volume.",
        )
    return n


@dataclass(frozen=True, eq=False)
class MapGrid:
    """Points of a map: ``points`` (*shape, 3) in mm, ``axes`` one 1-D array per grid
    dimension (mm along the named directions), ``frame`` the points' frame."""

    points: np.ndarray
    axes: tuple
    axis_names: tuple
    frame: str = "world"

    @property
    def shape(self) -> tuple:
        return self.points.shape[:-1]

    @classmethod
    def plane(cls, origin, u_direction, v_direction, u, v, *, names=("u", "v"), frame="world"):
        """Points ``origin + u·û + v·v̂`` for the values ``u``, ``v`` (mm) along two
        directions (normalized; they must not be parallel)."""
        o = np.asarray(origin, dtype=float).reshape(3)
        du = np.asarray(u_direction, dtype=float).reshape(3)
        dv = np.asarray(v_direction, dtype=float).reshape(3)
        if np.linalg.norm(np.cross(du, dv)) < 1e-9 * np.linalg.norm(du) * np.linalg.norm(dv):
            raise InputError("The two directions of a map plane are parallel (or zero).")
        du, dv = du / np.linalg.norm(du), dv / np.linalg.norm(dv)
        u, v = _axis(u, names[0]), _axis(v, names[1])
        U, V = np.meshgrid(u, v, indexing="ij")
        return cls(o + U[..., None] * du + V[..., None] * dv, (u, v), tuple(names), frame)

    @classmethod
    def horizontal(cls, z, x, y, *, frame="world"):
        """The plane Z = z over the x and y values (mm)."""
        return cls.plane((0, 0, z), (1, 0, 0), (0, 1, 0), x, y, names=("x", "y"), frame=frame)

    @classmethod
    def vertical(cls, y, x, z, *, frame="world"):
        """The plane Y = y over the x and z values (mm), e.g. 001's Y = 10 m."""
        return cls.plane((0, y, 0), (1, 0, 0), (0, 0, 1), x, z, names=("x", "z"), frame=frame)

    @classmethod
    def box(cls, x, y, z, *, frame="world"):
        """A 3-D grid over the x, y and z values (mm), e.g. 001's 10 m cube."""
        x, y, z = _axis(x, "x"), _axis(y, "y"), _axis(z, "z")
        X, Y, Z = np.meshgrid(x, y, z, indexing="ij")
        return cls(np.stack([X, Y, Z], axis=-1), (x, y, z), ("x", "y", "z"), frame)


@dataclass(frozen=True, eq=False)
class UncertaintyMap:
    """Predicted uncertainty at every point of a grid.

    Attributes:
        grid: the points and axes.
        radius: (*shape) radius (mm) of the sphere holding the true point with
            ``probability`` — the planner's "± x mm (95 %)"; NaN where not determined.
        mean_error: (*shape) expected distance error E‖δ‖ (mm), 001's ME Δd.
        std: (*shape, 3) coordinate standard uncertainties (mm).
        covariance: (*shape, 3, 3) mm².
        component_radius: name → (*shape): the radius from that contribution alone.
        determined: (*shape) False where the set-up does not fix the point.
        probability: the coverage probability of ``radius``.
        assumptions: what the map rests on.
    """

    grid: MapGrid
    radius: np.ndarray
    mean_error: np.ndarray
    std: np.ndarray
    covariance: np.ndarray
    component_radius: dict
    determined: np.ndarray
    probability: float
    assumptions: str

    def summary(self) -> dict:
        """Coverage and the spread of the radius over the determined points."""
        r = self.radius[self.determined]
        return {
            "points": int(self.radius.size),
            "determined": int(self.determined.sum()),
            "radius_min": float(r.min()) if r.size else float("nan"),
            "radius_median": float(np.median(r)) if r.size else float("nan"),
            "radius_max": float(r.max()) if r.size else float("nan"),
            "mean_error": float(np.mean(self.mean_error[self.determined]))
            if r.size
            else float("nan"),
        }


def _map(grid: MapGrid, prediction: PointPrediction, probability: float) -> UncertaintyMap:
    shape = grid.shape
    cov = prediction.covariance
    return UncertaintyMap(
        grid=grid,
        radius=radial_quantile(cov, probability).reshape(shape),
        mean_error=mean_radial_error(cov).reshape(shape),
        std=prediction.std.reshape(*shape, 3),
        covariance=cov.reshape(*shape, 3, 3),
        component_radius={
            k: radial_quantile(v, probability).reshape(shape)
            for k, v in prediction.components.items()
        },
        determined=prediction.determined.reshape(shape),
        probability=probability,
        assumptions=prediction.assumptions,
    )


#: Points per block when a map reports its progress (a few tenths of a second each).
PROGRESS_BLOCK_POINTS = 2048


def _predict_in_blocks(predict, points: np.ndarray, progress) -> PointPrediction:
    """``predict(points)``, in blocks with ``progress(fraction, message)`` between them.
    Every point's prediction depends on that point alone, so the blocks give exactly the
    predictions of one call."""
    if progress is None:
        return predict(points)
    n = len(points)
    progress(0.0, f"0 of {n:,} points")
    parts = []
    for start in range(0, n, PROGRESS_BLOCK_POINTS):
        parts.append(predict(points[start : start + PROGRESS_BLOCK_POINTS]))
        done = min(n, start + PROGRESS_BLOCK_POINTS)
        progress(done / n, f"{done:,} of {n:,} points")
    first = parts[0]
    return PointPrediction(
        np.concatenate([p.points for p in parts]),
        np.concatenate([p.covariance for p in parts]),
        {k: np.concatenate([p.components[k] for p in parts]) for k in first.components},
        np.concatenate([p.determined for p in parts]),
        first.frame,
        first.assumptions,
    )


def _check_grid(grid) -> MapGrid:
    if not isinstance(grid, MapGrid):
        raise InputError("A map needs a MapGrid (MapGrid.plane, .horizontal, .vertical, .box).")
    return grid


def network_map(
    stations,
    grid: MapGrid,
    *,
    noise=None,
    station_covariances=None,
    probability: float = PROBABILITY,
    progress: Callable[[float, str], None] | None = None,
) -> UncertaintyMap:
    """Map of the uncertainty of receivers intersected by a network (see
    :func:`core.uncertainty.points.predict_network` for the arguments).

    ``progress(fraction, message)``, if given, is called as blocks of points are done; it
    may raise to abandon the map (the exception propagates). It does not change the map."""
    grid = _check_grid(grid)
    prediction = _predict_in_blocks(
        lambda points: predict_network(
            stations, points, noise=noise, station_covariances=station_covariances
        ),
        grid.points.reshape(-1, 3),
        progress,
    )
    return _map(grid, prediction, probability)


def resection_map(
    station,
    array,
    grid: MapGrid,
    *,
    postures=None,
    noise=None,
    array_sigma: float | None = None,
    array_covariance=None,
    combination: str = "weighted",
    probability: float = PROBABILITY,
    progress: Callable[[float, str], None] | None = None,
) -> UncertaintyMap:
    """Map of the probe uncertainty of single-station resection with a receiver array (see
    :func:`core.uncertainty.points.predict_resection` for the arguments; ``progress`` as
    for :func:`network_map`)."""
    grid = _check_grid(grid)
    prediction = _predict_in_blocks(
        lambda points: predict_resection(
            station,
            array,
            points,
            postures=postures,
            noise=noise,
            array_sigma=array_sigma,
            array_covariance=array_covariance,
            combination=combination,
        ),
        grid.points.reshape(-1, 3),
        progress,
    )
    return _map(grid, prediction, probability)

"""The crew's planning answers: "at this point, with this set-up, expect ± x mm (95 %)", and
the best transmitter placement among candidates for a set of target points.

A *layout* is either one transmitter with the receiver array (single-station resection: a
:class:`~core.instruments.transmitter.Transmitter`, points in its tx frame, or a
:class:`~core.network.Station`, points in the world frame) or a network (two or more
stations, points in the world frame). The numbers come from
:mod:`core.uncertainty.points`; every answer carries the assumptions it rests on.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from core.errors import InputError
from core.instruments.array import ReceiverArray
from core.instruments.transmitter import Transmitter, rot_z
from core.network import Station
from core.uncertainty.coverage import PROBABILITY, radial_quantile
from core.uncertainty.points import PointPrediction, predict_network, predict_resection

#: Draws of the captures' estimated standard errors a planning answer averages over (see
#: ``predict_resection``'s ``weight_draws``): the weighted combination's σ as a capture gives
#: it on average, to about 1 %. Maps use the exact σ (0 draws) to stay fast.
DEFAULT_WEIGHT_DRAWS = 64


@dataclass(frozen=True, eq=False)
class PlanningAnswer:
    """What to expect at one point.

    Attributes:
        point: (3,) mm, in the layout's frame.
        radius: mm, the true point lies within this distance of the measured one with
            ``probability`` (NaN: not covered).
        expanded: (3,) per-coordinate expanded uncertainties (k = 1.96 at 95 %), mm.
        std: (3,) standard uncertainties, mm; covariance: (3, 3) mm².
        shares: contribution name → fraction of the variance it makes up.
        dominant: the largest contribution's name.
        determined: False where the layout does not cover the point.
        probability: coverage probability; assumptions: in words; message: the sentence.
    """

    point: np.ndarray
    radius: float
    expanded: np.ndarray
    std: np.ndarray
    covariance: np.ndarray
    shares: dict
    dominant: str
    determined: bool
    probability: float
    assumptions: str
    message: str


def _is_single(layout) -> bool:
    return isinstance(layout, Transmitter | Station)


def _predict(
    layout,
    points,
    *,
    array,
    noise,
    array_sigma,
    postures,
    station_covariances,
    combination,
    tip_covariance=None,
    weight_draws=0,
):
    if _is_single(layout):
        if not isinstance(array, ReceiverArray):
            raise InputError(
                "A single-transmitter layout positions the probe by resection, which needs "
                "the receiver array.",
                "Pass array=... (the calibrated receiver array).",
            )
        return predict_resection(
            layout,
            array,
            points,
            postures=postures,
            noise=noise,
            array_sigma=array_sigma,
            tip_covariance=tip_covariance,
            combination=combination,
            weight_draws=weight_draws,
        )
    stations = list(layout) if isinstance(layout, Sequence) else None
    if not stations or len(stations) < 2:
        raise InputError(
            "A layout is one transmitter (with the receiver array) or a network of two or "
            "more stations.",
        )
    return predict_network(stations, points, noise=noise, station_covariances=station_covariances)


def _format_point(p) -> str:
    return "(" + ", ".join(f"{v / 1000:.3f}" for v in p) + ") m"


def _answer(
    prediction: PointPrediction, m: int, probability: float, single: bool
) -> PlanningAnswer:
    cov = prediction.covariance[m]
    point = prediction.points[m]
    determined = bool(prediction.determined[m])
    radius = float(radial_quantile(cov, probability)) if determined else float("nan")
    shares = {k: float(prediction.share(k)[m]) for k in prediction.components}
    dominant = max(shares, key=lambda k: shares[k]) if determined else ""
    if determined:
        message = (
            f"At {_format_point(point)} with this set-up expect ± {radius:.2f} mm "
            f"({probability * 100:.0f} %): the measured point lies within {radius:.2f} mm of "
            f"the true one. {dominant.capitalize()} makes up {shares[dominant]:.0%} of it."
        )
    else:
        message = f"{_format_point(point)} is not covered by this set-up: " + (
            "the array's receivers there are beyond the fans' reach or too few see both fans."
            if single
            else "fewer than two transmitters' fans reach it, or it lies on the line through them."
        )
    return PlanningAnswer(
        point=point,
        radius=radius,
        expanded=prediction.expanded(probability)[m],
        std=prediction.std[m],
        covariance=cov,
        shares=shares,
        dominant=dominant,
        determined=determined,
        probability=probability,
        assumptions=prediction.assumptions,
        message=message,
    )


def expect_at(
    layout,
    point,
    *,
    array: ReceiverArray | None = None,
    noise=None,
    array_sigma: float | None = None,
    postures=None,
    station_covariances=None,
    combination: str = "weighted",
    tip_covariance=None,
    weight_draws: int = DEFAULT_WEIGHT_DRAWS,
    probability: float = PROBABILITY,
) -> PlanningAnswer:
    """The planning answer at one point: ± x mm at ``probability`` and what it rests on.

    See :func:`core.uncertainty.points.predict_resection` and ``predict_network`` for the
    arguments; ``array`` is required for a single-transmitter layout. ``combination``: a
    point's postures combined as the program combines them (``"weighted"``, the default)
    or by their plain mean (``"average"``, 000 Table 4's "Average"); ``tip_covariance``
    (mm², a calibrated probe tip's) and ``weight_draws`` (the captures' estimated standard
    errors, :data:`DEFAULT_WEIGHT_DRAWS`) as for ``predict_resection``.
    """
    p = np.asarray(point, dtype=float)
    if p.shape != (3,):
        raise InputError(f"The point must be three coordinates in mm; got shape {p.shape}.")
    prediction = _predict(
        layout,
        p[None],
        array=array,
        noise=noise,
        array_sigma=array_sigma,
        postures=postures,
        station_covariances=station_covariances,
        combination=combination,
        tip_covariance=tip_covariance,
        weight_draws=weight_draws,
    )
    return _answer(prediction, 0, probability, _is_single(layout))


# ---------------------------------------------------------------------------- placement
@dataclass(frozen=True, eq=False)
class PlacementRanking:
    """Candidate layouts ranked for a set of targets.

    Attributes:
        names: (C,) the candidates' names.
        radius: (C, T) the 95 % radius (mm) at each target (NaN: not covered).
        covered: (C,) targets each candidate covers.
        worst, mean: (C,) worst and mean radius over the covered targets (mm).
        order: (C,) candidate indices, best first: most targets covered, then the
            ``criterion`` (smallest first).
        criterion: "worst" or "mean".
        best: index of the best candidate; layouts: the candidates as given.
        assumptions: what the ranking rests on; message: the recommendation.
    """

    names: tuple
    radius: np.ndarray
    covered: np.ndarray
    worst: np.ndarray
    mean: np.ndarray
    order: np.ndarray
    criterion: str
    best: int
    layouts: tuple
    assumptions: str
    message: str

    def table(self) -> list[dict]:
        """Rows, best first, for a report or the planner's list."""
        return [
            {
                "rank": rank + 1,
                "name": self.names[c],
                "covered": int(self.covered[c]),
                "targets": int(self.radius.shape[1]),
                "worst_mm": float(self.worst[c]),
                "mean_mm": float(self.mean[c]),
            }
            for rank, c in enumerate(self.order)
        ]


def rank_placements(
    candidates,
    targets,
    *,
    names=None,
    array: ReceiverArray | None = None,
    noise=None,
    array_sigma: float | None = None,
    postures=None,
    station_covariances=None,
    combination: str = "weighted",
    tip_covariance=None,
    weight_draws: int = DEFAULT_WEIGHT_DRAWS,
    criterion: str = "worst",
    probability: float = PROBABILITY,
) -> PlacementRanking:
    """Rank candidate layouts (each a single transmitter or a network, see the module
    docstring) by how well they measure ``targets`` (T, 3): first by how many targets they
    cover, then by the worst (or mean) 95 % radius over them."""
    if criterion not in ("worst", "mean"):
        raise InputError(f"Unknown criterion {criterion!r}; use 'worst' or 'mean'.")
    layouts = tuple(candidates)
    if not layouts:
        raise InputError("No candidate placements were given.")
    T = np.asarray(targets, dtype=float)
    if T.ndim != 2 or T.shape[1] != 3 or len(T) == 0 or not np.all(np.isfinite(T)):
        raise InputError(f"Targets must be a finite (T, 3) array in mm; got shape {T.shape}.")
    names = tuple(names) if names is not None else tuple(_name(c, k) for k, c in enumerate(layouts))
    if len(names) != len(layouts):
        raise InputError(f"{len(names)} names were given for {len(layouts)} candidates.")
    radius = np.full((len(layouts), len(T)), np.nan)
    assumptions = ""
    for c, layout in enumerate(layouts):
        prediction = _predict(
            layout,
            T,
            array=array,
            noise=noise,
            array_sigma=array_sigma,
            postures=postures,
            station_covariances=station_covariances,
            combination=combination,
            tip_covariance=tip_covariance,
            weight_draws=weight_draws,
        )
        radius[c] = np.where(prediction.determined, prediction.radius(probability), np.nan)
        assumptions = prediction.assumptions
    covered = np.isfinite(radius).sum(axis=1)
    with np.errstate(invalid="ignore"):
        worst = np.where(
            covered > 0, np.nanmax(np.where(np.isfinite(radius), radius, -np.inf), axis=1), np.nan
        )
        mean = np.where(covered > 0, np.nansum(radius, axis=1) / np.maximum(covered, 1), np.nan)
    score = worst if criterion == "worst" else mean
    order = np.lexsort((np.nan_to_num(score, nan=np.inf), -covered))
    best = int(order[0])
    if covered[best] == 0:
        message = "None of the candidates covers any of the targets."
    else:
        message = (
            f"Best placement: {names[best]} — covers {covered[best]} of {len(T)} targets, "
            f"worst ± {worst[best]:.2f} mm, mean ± {mean[best]:.2f} mm ({probability * 100:.0f} %)."
        )
        if covered[best] < len(T):
            message += " No candidate covers every target."
    return PlacementRanking(
        names, radius, covered, worst, mean, order, criterion, best, layouts, assumptions, message
    )


def _name(layout, k: int) -> str:
    if isinstance(layout, Station):
        return f"candidate {k + 1}: station at {_format_point(layout.translation)}"
    if isinstance(layout, Sequence) and all(isinstance(s, Station) for s in layout):
        where = " + ".join(_format_point(s.translation) for s in layout)
        return f"candidate {k + 1}: stations at {where}"
    return f"candidate {k + 1}"


def upright_stations(transmitter: Transmitter, positions, heading: float = 0.0) -> list[Station]:
    """Candidate stations: ``transmitter`` levelled (axis vertical) at each of
    ``positions`` (N, 3) mm, its strobe direction turned by ``heading`` (rad) about Z."""
    P = np.asarray(positions, dtype=float)
    if P.ndim != 2 or P.shape[1] != 3:
        raise InputError(f"Positions must be (N, 3) in mm; got shape {P.shape}.")
    R = rot_z(np.asarray(heading, dtype=float))
    return [Station(transmitter, R, p) for p in P]


def with_added_station(fixed, transmitter: Transmitter, positions, heading: float = 0.0):
    """Network candidates: the ``fixed`` stations plus one more at each of ``positions``."""
    fixed = list(fixed)
    return [[*fixed, s] for s in upright_stations(transmitter, positions, heading)]

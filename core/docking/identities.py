"""Wrong point IDs found from the distances between points, before any transform.

The distance between two points is the same in every frame up to the scale, so
``|y_i − y_j| ≈ s |x_i − x_j|`` for every pair of correctly named points, whatever the
rotation and translation. A point whose ID is wrong (two IDs swapped, the probe on a
neighbouring mark, an ID typed wrong) disagrees with most of the others; the control point
it really sits on is the one whose distances to the good points match its own. With a free
scale only the ratios count: ``s`` is the median ratio of target to source distances.

:func:`propose` returns what it found as :class:`IdentityProposal` records — "measured 7
fits control point 6 within 1.2 mm" — that a page can offer with one click.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from core.docking.control_points import ControlPointSet, match

#: A pair of points agrees when its distances differ by at most this many σ of the
#: difference (both points' errors along the line, both sides).
AGREEMENT_SIGMAS = 4.0

ProposalKind = Literal["swap", "wrong ID", "measured twice", "no match"]


@dataclass(frozen=True)
class IdentityProposal:
    """One proposed correction of the measured points' IDs.

    Attributes:
        kind: "swap" (two measured IDs exchanged), "wrong ID" (the point fits a control
            point no other measured point is named after: an ID typed wrong, or the probe
            on a neighbouring mark), "measured twice" (it fits a control point another
            measured point already stands for: leave one out) or "no match" (it fits no
            control point: a blunder to measure again).
        renames: (measured ID, new ID) pairs that apply the proposal (empty for "measured
            twice" and "no match").
        measured: the measured point's ID; proposed: the control point it fits (or None).
        fit_mm: the largest disagreement of its distances to the good points under the
            proposal (mm); NaN for "no match".
    """

    kind: ProposalKind
    measured: str
    proposed: str | None
    fit_mm: float
    renames: tuple[tuple[str, str], ...] = ()

    @property
    def message(self) -> str:
        if self.kind == "swap":
            (a, b), _ = self.renames
            return (
                f"Measured {a} and {b} look swapped: measured {a} fits control point {b} and "
                f"measured {b} fits control point {a}, within {self.fit_mm:.1f} mm."
            )
        if self.kind == "wrong ID":
            return (
                f"Measured {self.measured} fits control point {self.proposed} within "
                f"{self.fit_mm:.1f} mm (wrong ID, or the probe on the neighbouring mark)."
            )
        if self.kind == "measured twice":
            return (
                f"Measured {self.measured} fits control point {self.proposed} within "
                f"{self.fit_mm:.1f} mm, which another measured point already stands for: "
                f"set {self.measured} off or measure it again."
            )
        return f"Measured {self.measured} fits no control point: measure it again or set it off."


@dataclass(frozen=True)
class IdentityReport:
    """Suspect IDs among the paired points, the scale used, and the proposals."""

    suspects: tuple[str, ...]
    scale: float
    proposals: tuple[IdentityProposal, ...]


def _sigma2(points: ControlPointSet, default: float) -> np.ndarray:
    """(N,) mean variance per coordinate of each point (mm²)."""
    if points.covariance is None:
        return np.full(len(points), default**2)
    return np.trace(points.covariance, axis1=1, axis2=2) / 3.0


def _distances(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2)


def propose(
    measured: ControlPointSet,
    control: ControlPointSet,
    *,
    scale_free: bool = True,
    exclude: tuple[str, ...] = (),
    default_sigma: float = 1.0,
) -> IdentityReport:
    """Find measured points whose ID does not fit, and the pairing that does.

    Args:
        measured: the measured points (e.g. transmitter frame), named by their IDs.
        control: the control points of the file (site frame), all of them: a wrong ID may
            point to one no measured point is named after.
        scale_free: compare distance ratios (True) or distances (False, scale 1).
        exclude: measured IDs to leave out (e.g. points set "off").
        default_sigma: σ (mm per coordinate) of points without covariances.
    """
    m = match(measured, control)
    keep = [k for k, i in enumerate(m.ids) if i not in set(exclude)]
    ids = tuple(m.ids[k] for k in keep)
    n = len(ids)
    if n < 5:  # a majority of the others must vouch for a point
        return IdentityReport((), float("nan"), ())
    x = m.first[keep]
    y = m.second[keep]
    var = (
        _sigma2(measured, default_sigma)[m.first_index[keep]]
        + _sigma2(control, default_sigma)[m.second_index[keep]]
    )
    D_x, D_y = _distances(x, x), _distances(y, y)
    off_diagonal = ~np.eye(n, dtype=bool)
    scale = float(np.median(D_y[off_diagonal] / D_x[off_diagonal])) if scale_free else 1.0
    tolerance = AGREEMENT_SIGMAS * np.sqrt(var[:, None] + var[None, :] + 1e-12)
    agrees = np.abs(D_y - scale * D_x) <= tolerance
    disagreements = np.sum(~agrees & off_diagonal, axis=1)
    suspect = disagreements > (n - 1) / 2
    good = np.flatnonzero(~suspect)
    suspects = tuple(ids[k] for k in np.flatnonzero(suspect))
    if len(good) < 3 or not suspects:
        return IdentityReport(suspects, scale, ())

    # Every control point of the file is a candidate for each suspect.
    control_xyz = control.coordinates
    control_var = _sigma2(control, default_sigma)
    x_var = _sigma2(measured, default_sigma)[m.first_index[keep]]
    paired_control = {int(m.second_index[k]): ids[j] for j, k in enumerate(keep)}
    fits: dict[str, tuple[int, float]] = {}
    for i in np.flatnonzero(suspect):
        refs = good
        d_measured = scale * np.linalg.norm(x[refs] - x[i], axis=1)
        d_control = np.linalg.norm(control_xyz[:, None, :] - y[None, refs, :], axis=2)
        limit = AGREEMENT_SIGMAS * np.sqrt(
            x_var[i] + control_var[:, None] + var[None, refs] + 1e-12
        )
        deviation = np.abs(d_control - d_measured[None, :])
        # The control point a reference stands for is at distance 0 from it: no candidate.
        deviation[d_control < 1e-9] = np.inf
        ok = np.all(deviation <= limit, axis=1)
        worst = np.max(deviation, axis=1)
        if ok.any():
            c = int(np.flatnonzero(ok)[np.argmin(worst[ok])])
            fits[ids[i]] = (c, float(worst[c]))
    return IdentityReport(suspects, scale, _proposals(suspects, fits, control, paired_control))


def _proposals(suspects, fits, control, paired_control) -> tuple[IdentityProposal, ...]:
    out: list[IdentityProposal] = []
    done: set[str] = set()
    for name in suspects:
        if name in done:
            continue
        if name not in fits:
            out.append(IdentityProposal("no match", name, None, float("nan")))
            continue
        c, fit = fits[name]
        target = control.ids[c]
        other = paired_control.get(c)
        if other is not None and other in fits and control.ids[fits[other][0]] == name:
            done.update((name, other))
            out.append(
                IdentityProposal(
                    "swap",
                    name,
                    target,
                    max(fit, fits[other][1]),
                    ((name, target), (other, name)),
                )
            )
        elif other is None:
            out.append(IdentityProposal("wrong ID", name, target, fit, ((name, target),)))
        else:
            out.append(IdentityProposal("measured twice", name, target, fit))
        done.add(name)
    return tuple(out)

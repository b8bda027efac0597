"""The posture advisor: before capturing, how much another posture would help a measured
point or the probe calibration, and which orientation change helps most
(:func:`advise_postures`).
"""

from __future__ import annotations

import contextlib
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy import linalg

from core.errors import GeometryError, InputError, TooFewObservationsError
from core.geometry.rotations import matrix_from_rotvec, skew
from core.instruments.array import ReceiverArray
from core.instruments.transmitter import Transmitter
from core.station.probe import calibrate_probe
from core.station.resection import DEFAULT_SIGMA, ResectionResult
from core.station.sensitivity import pose_sensitivity
from core.stats.conditioning import MAX_CONDITION


@dataclass(frozen=True, eq=False)
class PostureSuggestion:
    """One orientation change the crew could make next, and what it would give.

    ``rotation`` and ``translation`` are the suggested pose ``tx_from_array`` (the probe
    stays on the spot); ``predicted_covariance`` is that of the point (or the probe offset)
    once this posture is added, ``predicted_std_mm`` its root trace.
    """

    description: str
    axis_tx: np.ndarray
    angle_deg: float
    rotation: np.ndarray
    translation: np.ndarray
    predicted_covariance: np.ndarray
    predicted_std_mm: float
    improvement: float


@dataclass(frozen=True, eq=False)
class PostureAdvice:
    """The advisor's answer to "how many postures are enough, and which one next?".

    Attributes:
        target: "point" (the measured point, tx frame) or "probe" (the probe offset of a
            probe calibration, array frame).
        current_covariance: (3, 3) predicted covariance with the postures so far (mm²),
            with ``timing_part`` and ``array_part`` (from the array's calibration error,
            which is the same in every posture and so averages out only by turning the array).
        current_std_mm: root trace of the current covariance (inf: not yet determined).
        suggestions: candidate next postures, best first.
        plan_std_mm: predicted root trace after adding 1, 2, … postures, each time the best
            suggestion around the previous one (greedy).
        postures_needed: how many more postures reach ``target_mm`` (0 if already there),
            or None when the plan does not reach it (or no target was given).
    """

    target: str
    current_covariance: np.ndarray
    timing_part: np.ndarray
    array_part: np.ndarray
    current_std_mm: float
    suggestions: tuple[PostureSuggestion, ...]
    plan_std_mm: tuple[float, ...]
    postures_needed: int | None
    target_mm: float | None

    @property
    def best(self) -> PostureSuggestion | None:
        return self.suggestions[0] if self.suggestions else None

    def summary(self) -> str:
        """Two or three sentences for the crew."""
        what = "point" if self.target == "point" else "probe offset"
        if np.isfinite(self.current_std_mm):
            text = f"Predicted {what} uncertainty now: {self.current_std_mm:.2f} mm (3D, 1σ)."
        else:
            text = f"The {what} is not determined by these postures yet."
        if self.best is not None:
            text += f" Next: {self.best.description} (→ {self.best.predicted_std_mm:.2f} mm)."
        if self.target_mm is not None:
            if self.postures_needed == 0:
                text += f" The target of {self.target_mm:g} mm is reached."
            elif self.postures_needed is not None:
                text += (
                    f" About {self.postures_needed} more posture(s) reach {self.target_mm:g} mm."
                )
            else:
                text += (
                    f" {len(self.plan_std_mm)} more postures would not reach "
                    f"{self.target_mm:g} mm; the array calibration limits it."
                )
        return text


def _predict(target, sens, rotations, position_sigma, probe_offset, weighting):
    """Predicted (total, timing, array) covariance of the point or the probe offset."""
    if target == "point":
        maps = [np.hstack([np.zeros((3, 3)), np.eye(3)]) for _ in sens]  # the probe = T
        A = [np.eye(3) for _ in sens]
    else:
        maps = [np.hstack([-skew(R @ probe_offset), np.eye(3)]) for R in rotations]
        A = [np.hstack([R, -np.eye(3)]) for R in rotations]
    timing = linalg.block_diag(*(L @ s.cov_timing @ L.T for L, s in zip(maps, sens, strict=True)))
    gain = np.vstack([L @ s.array_gain for L, s in zip(maps, sens, strict=True)])
    A = np.vstack(A)
    if weighting == "joint":  # as combine_postures / calibrate_probe given tx and array
        W = np.linalg.inv(timing + position_sigma**2 * gain @ gain.T)
    else:  # as they weight without the array: by timing alone
        W = np.linalg.inv(timing)
    normal = A.T @ W @ A
    if np.linalg.cond(normal) > MAX_CONDITION:
        inf = np.full((3, 3), np.inf)
        return inf, inf, inf
    B = np.linalg.solve(normal, A.T @ W)
    timing_cov = B @ timing @ B.T
    array_gain = B @ gain
    array_cov = position_sigma**2 * array_gain @ array_gain.T
    # The unknowns are q (point) or (p, q) (probe): either way the first three are wanted.
    timing_cov, array_cov = timing_cov[:3, :3], array_cov[:3, :3]
    return timing_cov + array_cov, timing_cov, array_cov


def _describe(axis_kind: str, signed_angle: float, R_before, R_after, top, toward_tx, left):
    a = abs(np.degrees(signed_angle))
    if axis_kind == "up":
        sense = "counter-clockwise" if signed_angle > 0 else "clockwise"
        return f"turn the array {a:.0f}° {sense} (seen from above) about the vertical"
    if axis_kind == "handle":
        return f"roll the array {a:.0f}° about its own long axis"
    moved = R_after @ top - R_before @ top
    if axis_kind == "side":
        where = "toward" if moved @ toward_tx > 0 else "away from"
        return f"lean the array {a:.0f}° {where} the transmitter"
    side = "left" if moved @ left > 0 else "right"
    return f"lean the array {a:.0f}° to the {side} (seen from the transmitter)"


def advise_postures(
    tx: Transmitter,
    array: ReceiverArray,
    postures,
    *,
    target: Literal["point", "probe"] = "point",
    angle_sigma: float | None = None,
    position_sigma: float | None = None,
    probe_offset=None,
    angles_deg: Sequence[float] = (15.0, 30.0),
    target_mm: float | None = None,
    max_extra: int = 8,
    weighting: Literal["joint", "timing"] = "joint",
) -> PostureAdvice:
    """Predict the uncertainty the postures so far give, and which orientation change helps
    most (beyond the papers: "how many postures are enough?").

    The prediction is first-order, from the same Jacobians ``resect`` uses: each posture's
    pose error is driven by angle noise — for a solved posture the observations and sigmas
    it was solved with; for a pose and for the candidates ``angle_sigma`` — and by the
    array's calibration error, the *same* error in every posture, so it shrinks only as far
    as different orientations decorrelate it. Postures are combined as
    :func:`core.station.postures.combine_postures` and
    :func:`core.station.probe.calibrate_probe` combine them: given the transmitter and the
    array, by generalized least squares with that shared error (``weighting="joint"``),
    else by their timing covariances alone (``"timing"`` — then a posture can even make it
    worse).

    Candidate next postures pivot the array about the probe tip, starting from the latest
    posture: lean toward / away from the transmitter, lean left / right, turn about the
    vertical, roll about the array's own axis, each by every angle of ``angles_deg``.
    Candidates that put a receiver beyond the fans' reach are skipped.

    Parameters
    ----------
    tx, array : Transmitter, ReceiverArray
        The instruments the postures were (or will be) solved with.
    postures : sequence
        Resection results or poses (anything with ``.rotation`` and ``.translation``:
        ``tx_from_array``).
    target : {"point", "probe"}
        "point" for a measured point; "probe" for a probe calibration, where the array frame
        is the uncalibrated one and ``probe_offset`` is the tip in it.
    angle_sigma : float, optional
        rad per averaged angle for poses and candidates; default the median of the solved
        postures' sigmas.
    position_sigma : float, optional
        The array's calibration error, mm per coordinate; default ``array.position_sigma``.
    probe_offset : array_like (3,), optional
        With ``target="probe"``: default from :func:`core.station.probe.calibrate_probe`
        when it can solve, else the frame origin.
    angles_deg : sequence of float
        The tilts and turns to try, in degrees.
    target_mm : float, optional
        Desired root-trace uncertainty; the answer says how many more postures reach it,
        following the greedy plan up to ``max_extra``.
    max_extra : int
        Length of the greedy plan.
    weighting : {"joint", "timing"}
        How the postures will be combined (see above).

    Returns
    -------
    PostureAdvice
        The predicted uncertainty now (and its timing and array parts), the ranked
        suggestions, the plan and how many postures reach ``target_mm``.

    Raises
    ------
    InputError, TooFewObservationsError, GeometryError
        Bad options, no posture, a posture the fans barely reach or a point on the axis.

    Examples
    --------
    Two postures of the seed-000 scene, and what to do next:

    >>> import numpy as np
    >>> from core.scenes.seed000 import (
    ...     seed000_array, seed000_nest_postures, seed000_transmitter, simulate_angles)
    >>> from core.station.resection import resect
    >>> tx, array = seed000_transmitter(), seed000_array()
    >>> _, poses = seed000_nest_postures()
    >>> rng = np.random.default_rng(0)
    >>> solved = [resect(tx, array, simulate_angles(tx, array, p, rng, sigma=2e-6), sigma=2e-6)
    ...           for p in poses[:2]]
    >>> advice = advise_postures(tx, array, solved)
    >>> advice.best.description
    'lean the array 15° toward the transmitter'
    >>> advice.best.predicted_std_mm < advice.current_std_mm
    True
    """
    angle_sigma, sigma_x = _check_options(
        postures, target, weighting, angle_sigma, position_sigma, array
    )
    rotations = [np.asarray(p.rotation, dtype=float) for p in postures]
    translations = [np.asarray(p.translation, dtype=float) for p in postures]
    probe_offset = _probe_offset_for(target, postures, probe_offset)
    tip = np.mean([R @ probe_offset + T for R, T in zip(rotations, translations, strict=True)], 0)
    sens = _sensitivities(tx, array, postures, rotations, translations, angle_sigma)
    total, timing, arr = _predict(target, sens, rotations, sigma_x, probe_offset, weighting)
    advisor = _Advisor(
        tx, array, target, weighting, angle_sigma, sigma_x, probe_offset, tip, angles_deg
    )
    current = _root_trace(total)
    suggestions = advisor.ranked(rotations[-1], sens, rotations, current)
    plan = advisor.greedy_plan(sens, rotations, current, max_extra)
    needed = None
    if target_mm is not None:
        if current <= target_mm:
            needed = 0
        else:
            reached = [i + 1 for i, std in enumerate(plan) if std <= target_mm]
            needed = reached[0] if reached else None
    return PostureAdvice(
        target=target,
        current_covariance=total,
        timing_part=timing,
        array_part=arr,
        current_std_mm=current,
        suggestions=tuple(suggestions),
        plan_std_mm=tuple(plan),
        postures_needed=needed,
        target_mm=target_mm,
    )


def _check_options(postures, target, weighting, angle_sigma, position_sigma, array):
    """The advisor's options checked; returns (angle σ in rad, array position σ in mm)."""
    if target not in ("point", "probe"):
        raise InputError(f"Unknown advisor target {target!r}; use 'point' or 'probe'.")
    if weighting not in ("joint", "timing"):
        raise InputError(f"Unknown weighting {weighting!r}; use 'joint' or 'timing'.")
    if angle_sigma is None:
        sigmas = [
            p.sigma[np.isfinite(p.residuals)] for p in postures if isinstance(p, ResectionResult)
        ]
        angle_sigma = float(np.median(np.concatenate(sigmas))) if sigmas else DEFAULT_SIGMA
    if not (np.isfinite(angle_sigma) and angle_sigma > 0):
        raise InputError("angle_sigma must be a positive angle in rad.")
    sigma_x = array.position_sigma if position_sigma is None else float(position_sigma)
    if not (np.isfinite(sigma_x) and sigma_x >= 0):
        raise InputError("position_sigma must be a finite, non-negative length in mm.")
    if len(postures) == 0:
        raise TooFewObservationsError(
            "The advisor needs at least one captured posture.", "Capture a posture first."
        )
    return angle_sigma, sigma_x


def _probe_offset_for(target, postures, probe_offset) -> np.ndarray:
    """The tip in the array frame: the origin for a point (the array is calibrated); for a
    probe calibration the given offset, else a calibration of the postures so far."""
    if target != "probe":
        return np.zeros(3)
    if probe_offset is None:
        probe_offset = np.zeros(3)
        if len(postures) >= 3 and all(isinstance(p, ResectionResult) for p in postures):
            with contextlib.suppress(GeometryError, TooFewObservationsError, InputError):
                probe_offset = calibrate_probe(postures, min_postures=3).offset
    return np.asarray(probe_offset, dtype=float).reshape(3)


def _sensitivities(tx, array, postures, rotations, translations, angle_sigma):
    """Each posture's sensitivity: a solved one with the observations and sigmas it was
    solved with, a bare pose with ``angle_sigma``."""
    sens = []
    for posture, R, T in zip(postures, rotations, translations, strict=True):
        if isinstance(posture, ResectionResult):
            s = pose_sensitivity(tx, array, R, T, posture.sigma, np.isfinite(posture.residuals))
        else:
            s = pose_sensitivity(tx, array, R, T, angle_sigma)
        if s is None:
            raise GeometryError(
                "A posture has fewer than 3 receivers that the fans reach, so its "
                "uncertainty cannot be predicted.",
                "Check the postures given to the advisor.",
            )
        sens.append(s)
    return sens


def _root_trace(cov) -> float:
    return float(np.sqrt(np.trace(cov))) if np.all(np.isfinite(cov)) else float("inf")


class _Advisor:
    """The candidate orientation changes about the tip, ranked by the uncertainty they
    predict. Axes are those the crew sees from the transmitter: toward it, left, up."""

    def __init__(
        self, tx, array, target, weighting, angle_sigma, sigma_x, probe_offset, tip, angles_deg
    ):
        self.tx, self.array, self.target, self.weighting = tx, array, target, weighting
        self.angle_sigma, self.sigma_x, self.angles_deg = angle_sigma, sigma_x, angles_deg
        self.probe_offset, self.tip = probe_offset, tip
        horizontal = np.array([tip[0], tip[1], 0.0])
        if np.linalg.norm(horizontal) < 1e-9:
            raise GeometryError("The point lies on the transmitter's axis; no advice possible.")
        self.toward_tx = -horizontal / np.linalg.norm(horizontal)
        self.up = np.array([0.0, 0.0, 1.0])
        # Horizontal and perpendicular to the line of sight; seen from the transmitter
        # looking along −toward_tx, ẑ × that is the left.
        self.side = np.cross(self.up, -self.toward_tx)
        centroid = array.positions.mean(axis=0) - probe_offset
        self.top = centroid / np.linalg.norm(centroid)  # tip → receivers, in the array frame

    def candidates(self, R_base):
        """Every reachable pivot of the array about the tip from ``R_base``."""
        handle = R_base @ self.top
        axes = (("side", self.side), ("sight", -self.toward_tx), ("up", self.up))
        for kind, axis in (*axes, ("handle", handle)):
            for degrees in self.angles_deg:
                for sign in (1.0, -1.0):
                    angle = sign * np.radians(degrees)
                    R_new = matrix_from_rotvec(axis * angle) @ R_base
                    T_new = self.tip - R_new @ self.probe_offset
                    s = pose_sensitivity(self.tx, self.array, R_new, T_new, self.angle_sigma)
                    reached = self.tx.predict_angles(
                        self.array.in_frame(R_new, T_new), unreachable="nan"
                    )
                    if s is None or not np.isfinite(reached).all():
                        continue
                    text = _describe(
                        kind, angle, R_base, R_new, self.top, self.toward_tx, self.side
                    )
                    yield text, axis, degrees, R_new, T_new, s

    def ranked(self, R_base, sens_now, rotations_now, reference) -> list[PostureSuggestion]:
        out = []
        for text, axis, degrees, R_new, T_new, s in self.candidates(R_base):
            cov, _, _ = _predict(
                self.target,
                [*sens_now, s],
                [*rotations_now, R_new],
                self.sigma_x,
                self.probe_offset,
                self.weighting,
            )
            std = _root_trace(cov)
            gain = (1.0 - std / reference) if np.isfinite(reference) else 1.0
            out.append(
                PostureSuggestion(
                    text, axis.copy(), float(degrees), R_new, T_new, cov, std, float(gain)
                )
            )
        out.sort(key=lambda s: s.predicted_std_mm)
        return out

    def greedy_plan(self, sens, rotations, current, max_extra) -> list[float]:
        """The predicted σ after each of up to ``max_extra`` more postures, each the best
        suggestion around the one before."""
        plan = []
        plan_sens, plan_rot = list(sens), list(rotations)
        base, reference = rotations[-1], current
        for _ in range(max_extra):
            options = self.ranked(base, plan_sens, plan_rot, reference)
            if not options:
                break
            best = options[0]
            plan_rot.append(best.rotation)
            plan_sens.append(
                pose_sensitivity(
                    self.tx, self.array, best.rotation, best.translation, self.angle_sigma
                )
            )
            base, reference = best.rotation, best.predicted_std_mm
            plan.append(best.predicted_std_mm)
        return plan

"""Quality gates of a posture capture: what the crew sees live while holding the array.

Four checks on an :class:`~core.capture.results.AveragedAngles` — every receiver visible,
the angle scatter of one revolution below a limit, the array held still (no drift of any
angle across the window beyond noise), and no data gaps — each with its value, its limit,
whether it passes, and a message that says what was found and what to do.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from core.capture.results import AveragedAngles
from core.errors import InputError

#: Default limit of the quality gate on the scatter of one revolution's angle: 2.5e-5 rad ≈ 5″,
#: several times what a steady transmitter gives (≈ 1″ at 10 ns timing jitter and 50 Hz).
DEFAULT_SCATTER_LIMIT_RAD = 2.5e-5

#: Default limit of the "held still" gate on an angle's change across the window:
#: 1e-5 rad ≈ 2″, i.e. 0.1 mm at 10 m.
DEFAULT_STILL_LIMIT_RAD = 1e-5

#: A drift must also exceed this many standard errors to fail the "held still" gate, so that
#: timing noise alone never does.
STILL_SIGNIFICANCE = 4.0


@dataclass(frozen=True)
class QualityGate:
    """One live check of a capture, for the crew.

    ``value`` and ``threshold`` are in ``unit`` (rad, receivers or s, as core computes);
    ``value_text`` and ``threshold_text`` are the same for people (arc-seconds for angles).
    ``passed`` says whether the check holds now and ``message`` says, in the crew's words,
    what it found and what to do.
    """

    name: str
    label: str
    value: float
    threshold: float
    passed: bool
    message: str
    unit: str

    @property
    def value_text(self) -> str:
        return _for_people(self.value, self.unit)

    @property
    def threshold_text(self) -> str:
        return _for_people(self.threshold, self.unit)


def _for_people(value: float, unit: str) -> str:
    if not np.isfinite(value):
        return "–"
    if unit == "rad":
        return f"{_arcsec(value):.1f}″"
    if unit == "receivers":
        return f"{value:.0f}"
    return f"{value:.2f} {unit}"


def _arcsec(rad: float) -> float:
    return float(np.degrees(rad) * 3600.0)


def evaluate_gates(
    averaged: AveragedAngles,
    *,
    scatter_limit_rad: float = DEFAULT_SCATTER_LIMIT_RAD,
    still_limit_rad: float = DEFAULT_STILL_LIMIT_RAD,
    names: Sequence[str] | None = None,
) -> tuple[QualityGate, ...]:
    """The quality gates of a capture: every receiver visible, angle scatter below a limit,
    the array held still, and no data gaps. Works on any :class:`AveragedAngles`, live or
    read back from a project."""
    labels = list(names) if names is not None else [f"receiver {i}" for i in averaged.receiver_ids]
    if len(labels) != len(averaged.receiver_ids):
        raise InputError(f"{len(labels)} names for {len(averaged.receiver_ids)} receivers.")
    return (
        _visible_gate(averaged, labels),
        _scatter_gate(averaged, labels, scatter_limit_rad),
        _still_gate(averaged, labels, still_limit_rad),
        _continuous_gate(averaged),
    )


def _visible_gate(averaged: AveragedAngles, labels: list[str]) -> QualityGate:
    n = len(labels)
    ok = averaged.usable
    if ok.all():
        visible_msg = f"All {n} receivers visible."
    else:
        reasons = []
        for k in np.flatnonzero(~ok):
            if averaged.used[k].max(initial=0) == 0:
                reasons.append(f"{labels[k]} not seen")
            else:
                reasons.append(
                    f"{labels[k]} {int(averaged.used[k].min())} good revolutions of "
                    f"{averaged.revolutions}"
                    + (
                        f", blocked {averaged.longest_blocked_s[k]:.1f} s"
                        if averaged.longest_blocked_s[k] > 0.1
                        else ""
                    )
                )
        visible_msg = (
            f"{int(ok.sum())} of {n} receivers usable: " + "; ".join(reasons) + ". "
            "Clear the line of sight and turn the array so every receiver faces the transmitter."
        )
    return QualityGate(
        "visible",
        "Every receiver visible",
        float(ok.sum()),
        float(n),
        bool(ok.all()),
        visible_msg,
        "receivers",
    )


def _scatter_gate(averaged: AveragedAngles, labels: list[str], limit: float) -> QualityGate:
    std = np.where(averaged.usable[:, None], averaged.std, np.nan)
    if np.isfinite(std).any():
        worst = np.unravel_index(np.nanargmax(std), std.shape)
        value = float(std[worst])
        passed = value <= limit
        where = f"{labels[worst[0]]}, fan {worst[1] + 1}"
        scatter_msg = (
            f"Angle scatter {_arcsec(value):.1f}″ per revolution at worst ({where}); limit "
            f"{_arcsec(limit):.1f}″."
            + (
                ""
                if passed
                else " Check for reflections, vibration or heat shimmer, then capture again."
            )
        )
    else:
        value, passed = float("nan"), False
        scatter_msg = "No receiver has enough revolutions to judge the scatter yet."
    return QualityGate("scatter", "Angle scatter", value, limit, passed, scatter_msg, "rad")


def _still_gate(averaged: AveragedAngles, labels: list[str], limit_rad: float) -> QualityGate:
    drift = np.where(averaged.usable[:, None], np.abs(averaged.drift), np.nan)
    limit = np.maximum(limit_rad, STILL_SIGNIFICANCE * averaged.drift_standard_errors)
    ratio = drift / limit
    if np.isfinite(ratio).any():
        worst = np.unravel_index(np.nanargmax(ratio), ratio.shape)
        value, threshold = float(drift[worst]), float(limit[worst])
        passed = value <= threshold
        where = f"{labels[worst[0]]}, fan {worst[1] + 1}"
        still_msg = (
            f"Array held still: largest angle change across the {averaged.duration_s:.1f} s "
            f"window {_arcsec(value):.1f}″ ({where}); limit {_arcsec(threshold):.1f}″."
            if passed
            else f"The array moved: {where} changed by {_arcsec(value):.1f}″ across the "
            f"{averaged.duration_s:.1f} s window (limit {_arcsec(threshold):.1f}″). Hold the "
            "array still on the point and capture again."
        )
    else:
        value, threshold, passed = float("nan"), float(limit_rad), False
        still_msg = "Not enough revolutions yet to tell whether the array is still."
    return QualityGate("still", "Array held still", value, threshold, passed, still_msg, "rad")


def _continuous_gate(averaged: AveragedAngles) -> QualityGate:
    lost = float(sum(b - a for a, b in averaged.gaps))
    if averaged.gaps:
        gap_msg = (
            f"{len(averaged.gaps)} data gap(s), {lost:.2f} s in all: the link or the beam was "
            "lost. Capture again if the array may have moved meanwhile."
        )
    else:
        gap_msg = "No data gaps."
    return QualityGate("continuous", "No data gaps", lost, 0.0, not averaged.gaps, gap_msg, "s")

"""Solving from what a project holds — the same functions at capture time and when a saved
project is reviewed, so that re-solving with the stored settings gives the stored results
(and re-solving with other settings shows what they change).

* a posture: raw events → :func:`core.capture.average_sweeps` →
  :func:`core.station.resection.resect`;
* a point: its included postures → :func:`core.station.postures.combine_postures`;
* a probe calibration: the calibration postures → :func:`core.station.probe.calibrate_probe`;
* a docking: the stored inputs → :func:`core.docking.estimate.dock`;
* a network: the stored problem → :func:`core.network.calibrate_network`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core import network
from core.capture import AveragedAngles, PostureCapture, average_sweeps
from core.capture.events import EventBlock
from core.docking import estimate as helmert
from core.docking.checks import judge_docking
from core.docking.control_points import ControlPointSet
from core.errors import InputError
from core.instruments.array import ReceiverArray
from core.instruments.transmitter import Transmitter
from core.project import records
from core.project.rawevents import RawEvents
from core.station.postures import PostureSet, combine_postures
from core.station.probe import ProbeCalibration, calibrate_probe
from core.station.resection import ResectionResult, resect


@dataclass(frozen=True, eq=False)
class PostureSolution:
    """A posture solved from its raw events with ``settings`` — not stored anywhere yet."""

    settings: records.SolveSettings
    averaged: AveragedAngles
    resection: ResectionResult


def solve_posture(
    events: RawEvents | EventBlock,
    transmitter: records.TransmitterRecord,
    array: records.ArrayRecord,
    settings: records.SolveSettings,
    *,
    geometry=None,
) -> PostureSolution:
    """Average a posture's raw events and resect the array from them.

    The events of ``transmitter.channel`` are averaged per receiver (the array's receiver
    IDs, in array order) with ``settings.averaging``; the resection uses the averaging's
    standard errors (``sigma_source="capture"``) or ``settings.sigma``. ``geometry``
    overrides the array's receiver positions (the geometry a calibration posture was
    captured with).
    """
    block = events.load() if isinstance(events, RawEvents) else events
    averaged = average_sweeps(
        block.events,
        block.tick_hz,
        array.receiver_ids,
        transmitter.channel,
        **dict(settings.averaging),
    )
    result = resect_averaged(
        transmitter.transmitter,
        geometry if geometry is not None else array.array,
        averaged,
        settings,
    )
    return PostureSolution(settings, averaged, result)


def angle_sigmas(averaged: AveragedAngles, settings: records.SolveSettings):
    """The a-priori angle sigmas (rad) a posture is solved with: with ``sigma_source=
    "capture"`` the averaging's standard errors, ``settings.missing_sigma`` where there is
    none (NaN) and at least ``settings.sigma_floor``; else ``settings.sigma``."""
    if settings.sigma_source != "capture":
        return settings.sigma
    errors = np.asarray(averaged.standard_errors, dtype=float)
    filled = np.where(np.isfinite(errors), errors, settings.missing_sigma)
    return np.maximum(filled, settings.sigma_floor)


def resect_averaged(
    tx: Transmitter,
    array: ReceiverArray,
    averaged: AveragedAngles,
    settings: records.SolveSettings,
) -> ResectionResult:
    """Resect a posture from its averaged angles with ``settings`` — the one function the
    live capture (``app.capture_flow``) and every re-solve call, so that a stored posture
    is reproduced to the digit."""
    return resect(
        tx,
        array,
        averaged.angles,
        sigma=angle_sigmas(averaged, settings),
        **settings.resect_options(),
    )


def solve_capture(
    capture: PostureCapture,
    transmitter: records.TransmitterRecord,
    array: records.ArrayRecord,
    settings: records.SolveSettings | None = None,
) -> tuple[EventBlock, PostureSolution]:
    """A finished live capture as the project stores it: its raw events, and their solution
    with the gaps the transport noted kept in the settings (so re-solving sees them too)."""
    settings = settings or records.SolveSettings()
    averaging = {**dict(settings.averaging), "noted_gaps": capture.noted_gaps}
    settings = records.SolveSettings(
        **{**_fields(settings), "averaging": averaging},
    )
    block = EventBlock(capture.events, capture.tick_hz, "capture")
    return block, solve_posture(block, transmitter, array, settings)


def _fields(settings: records.SolveSettings) -> dict:
    return {name: getattr(settings, name) for name in settings.__dataclass_fields__}


def solve_point(state: records.ProjectState, point_id: str, options=None) -> PostureSet:
    """The combined estimate of a point from its included postures (default: its options)."""
    point = state.points[point_id]
    postures = point.included
    if not postures:
        raise InputError(f"Point {point.name} has no solved, included posture to combine.")
    options = dict(point.estimate_options if options is None else options)
    same = {(p.transmitter_id, p.array_id) for p in postures}
    tx = array = tip = None
    if len(same) == 1:  # one set-up: its array's calibration error can be modelled
        tx_id, array_id = same.pop()
        record = state.arrays[array_id]
        tx, array = state.transmitters[tx_id].transmitter, record.array
        if record.source == "calibrated" and record.probe_calibration is not None:
            # The array was re-expressed about the calibrated tip: its error moves the tip.
            tip = record.probe_calibration.offset_covariance
    return combine_postures(
        [p.resection for p in postures],
        tx=tx,
        array=array,
        tip_covariance=tip,
        labels=[p.label or p.id for p in postures],
        **options,
    )


def solve_probe_calibration(
    state: records.ProjectState, array_id: str, options=None
) -> ProbeCalibration:
    """The probe calibration of an array from its calibration postures (default: its
    stored options)."""
    record = state.arrays[array_id]
    postures = record.calibration_included
    if not postures:
        raise InputError(f"Array {record.serial or array_id} has no calibration postures.")
    transmitters = {p.transmitter_id for p in postures}
    tx = state.transmitters[transmitters.pop()].transmitter if len(transmitters) == 1 else None
    geometry = record.calibration_array or record.array
    options = dict(record.calibration_options if options is None else options)
    return calibrate_probe([p.resection for p in postures], tx=tx, array=geometry, **options)


def solve_docking(
    record: records.DockingRecord,
    control_points: ControlPointSet,
    settings: records.DockingSettings | None = None,
):
    """The docking ``site_from_tx`` of ``record``'s transmitter-frame points to the control
    points, with ``settings`` (default: the record's own)."""
    settings = settings or record.settings
    return helmert.dock(
        record.source,
        control_points,
        settings.scale,
        use=dict(record.use) or None,
        **dict(settings.options),
    )


def docking_verdict(record: records.DockingRecord):
    """The verdict on a stored docking with its own check tolerance (a project setting kept
    in its :class:`~core.project.records.DockingSettings`)."""
    if record.estimate is None:
        raise InputError("This docking has no estimate to judge.", "Compute the transform.")
    return judge_docking(record.estimate, record.settings.tolerance())


def solve_network(record: records.NetworkRecord, settings: records.NetworkSettings | None = None):
    """The network calibration of ``record``'s problem with ``settings`` (default: the
    record's own; the seed is stored, so a PSO run is repeated exactly)."""
    settings = settings or record.settings
    return network.calibrate_network(record.problem, **dict(settings.options))

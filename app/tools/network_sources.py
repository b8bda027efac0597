"""Where a network calibration's observations come from: a live capture of the frame, or a
seeded simulated scene for training and the demo.

Each source gives a :class:`NetworkObservations`: the transmitters seen (with nominal
internal parameters where they are known), the receivers, their averaged scan angles, and
what is known about the frame (its geometry, the distances and points a scheme would use).
The scenes are built from ``core.scenes.seed001`` alone; nothing is computed here.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from app.tools.network_capture import FrameCaptureResult
from core.errors import TooFewObservationsError
from core.instruments.array import ReceiverArray
from core.instruments.files import TransmitterFile
from core.instruments.transmitter import Transmitter
from core.network import Station
from core.scenes import seed001 as sc
from core.station.resection import DEFAULT_SIGMA
from core.units import ARCSEC

#: Standard errors of averaged angles are never taken below this (rad, 0.02″): a receiver
#: whose angles were unusually steady must not get an unbounded weight (as in a posture).
SIGMA_FLOOR = 1e-7


@dataclass(frozen=True)
class KnownDistanceRow:
    first: str
    second: str
    distance: float  # mm
    sigma: float  # mm


@dataclass(frozen=True)
class KnownPointRow:
    receiver: str
    coordinates: tuple[float, float, float]  # mm
    sigma: float  # mm, 0 = fixed


@dataclass(frozen=True, eq=False)
class NetworkObservations:
    """The observed angles of a network and what comes with them.

    Attributes:
        source: "live", "table1" or "hall"; description: one line for the window.
        transmitter_names, transmitter_ids: the transmitters (ids: their channel in the
            event stream; the scene's index for simulations).
        nominal: the internal parameters each transmitter is known to have (a factory file,
            the scene's), or None where the crew must enter them.
        receiver_names, receiver_channels: the frame's receivers.
        angles: (S, M, 2) averaged scan angles, rad, NaN where unseen.
        standard_errors: (S, M, 2) rad from a capture (None for a scene, whose σ is typed).
        frame: (M, 3) mm — the frame's own coordinates of its receivers, where measured.
        frame_sigma: mm per coordinate of ``frame``.
        distances, known_points: what the source states about scale and datum.
        truth: the true stations of a simulated scene (for training: compare against them).
        capture: the live capture (raw events), if any.
    """

    source: str
    description: str
    transmitter_names: tuple[str, ...]
    transmitter_ids: tuple[int, ...]
    nominal: tuple[TransmitterFile | None, ...]
    receiver_names: tuple[str, ...]
    receiver_channels: tuple[int, ...]
    angles: np.ndarray
    standard_errors: np.ndarray | None = None
    frame: np.ndarray | None = None
    frame_sigma: float = 0.0
    distances: tuple[KnownDistanceRow, ...] = ()
    known_points: tuple[KnownPointRow, ...] = ()
    truth: tuple[Station, ...] | None = None
    truth_receivers: np.ndarray | None = None
    capture: FrameCaptureResult | None = None

    @property
    def shape(self) -> tuple[int, int]:
        return self.angles.shape[0], self.angles.shape[1]

    def seen_by(self) -> np.ndarray:
        """(M,) how many transmitters saw each receiver with both fans."""
        return np.isfinite(self.angles).all(axis=2).sum(axis=0)

    def sigma(self, apriori: float) -> np.ndarray:
        """(S, M, 2) angle σ: the capture's standard errors (floored) or ``apriori``."""
        if self.standard_errors is None:
            return np.full(self.angles.shape, float(apriori))
        se = np.where(np.isfinite(self.standard_errors), self.standard_errors, DEFAULT_SIGMA)
        return np.maximum(se, SIGMA_FLOOR)


def _named(tx: Transmitter, name: str) -> Transmitter:
    return dataclasses.replace(tx, name=name)


# ---------------------------------------------------------------------------- scenes
def table_i_scene(
    *,
    constant_arcsec: float = 15.0,
    random_arcsec: float = 5.0,
    distribution: str = "uniform",
    seed: int = 0,
) -> NetworkObservations:
    """001 Table I: two transmitters 10 m apart, the six-receiver frame 10 m away, its
    fifteen distances (Table I's distance scheme) and R1–R5 (its coordinate scheme), angles
    with 001's scan-angle error (default §V.A.3's 15″ + 5″ × rand)."""
    error = sc.ScanAngleError(constant_arcsec, random_arcsec, distribution)
    draw = "rand" if distribution == "uniform" else "randn"
    stations = sc.table_i_stations()
    frame = sc.table_i_frame()
    angles = error.apply(sc.observe(stations, frame), np.random.default_rng(seed))
    names = tuple(f"R{m + 1}" for m in range(len(frame)))
    nominal = tuple(
        TransmitterFile(
            _named(s.transmitter, s.name),
            model="001 Table I",
            serial=s.name,
            parametrization="inclinations",
        )
        for s in stations
    )
    distances = tuple(
        KnownDistanceRow(names[i - 1], names[j - 1], d, 0.01)
        for (i, j), d in sc.TABLE_I_DISTANCES.items()
    )
    known = tuple(KnownPointRow(names[m], tuple(sc.TABLE_I_FRAME[m]), 0.0) for m in range(5))
    return NetworkObservations(
        source="table1",
        description=(
            f"Simulated 001 Table I scene: 2 transmitters, 6 frame receivers, scan-angle error "
            f"{constant_arcsec:g}″ + {random_arcsec:g}″ × {draw}"
            f", seed {seed}."
        ),
        transmitter_names=tuple(s.name for s in stations),
        transmitter_ids=tuple(range(len(stations))),
        nominal=nominal,
        receiver_names=names,
        receiver_channels=tuple(range(len(frame))),
        angles=angles,
        frame=frame,
        frame_sigma=0.0,
        distances=distances,
        known_points=known,
        truth=stations,
        truth_receivers=frame,
    )


def hall_scene(
    *, transmitters: int = 4, bars: int = 20, noise_arcsec: float = 2.0, seed: int = 7
) -> NetworkObservations:
    """A simulated production hall (``core.scenes.seed001.hall_network``): transmitters
    along the walls, scale bars of 1 m in the middle, some lines of sight blocked."""
    rng = np.random.default_rng(seed)
    hall = sc.hall_network(rng, transmitters=transmitters, bars=bars)
    angles = hall.angles(rng, noise_arcsec * ARCSEC)
    names = tuple(f"B{b + 1}a" for b in range(bars)) + tuple(f"B{b + 1}b" for b in range(bars))
    nominal = tuple(
        TransmitterFile(
            _named(s.transmitter, s.name),
            model="simulated hall",
            serial=s.name,
            parametrization="inclinations",
        )
        for s in hall.stations
    )
    distances = tuple(KnownDistanceRow(names[i], names[j], d, 0.01) for i, j, d in hall.distances)
    return NetworkObservations(
        source="hall",
        description=(
            f"Simulated hall: {transmitters} transmitters, {bars} scale bars of 1 m, angle "
            f"noise {noise_arcsec:g}″, seed {seed}."
        ),
        transmitter_names=tuple(s.name for s in hall.stations),
        transmitter_ids=tuple(range(transmitters)),
        nominal=nominal,
        receiver_names=names,
        receiver_channels=tuple(range(len(names))),
        angles=angles,
        distances=distances,
        truth=hall.stations,
        truth_receivers=hall.points,
    )


# ---------------------------------------------------------------------------- live
def captured(
    result: FrameCaptureResult,
    frame: ReceiverArray | None,
    nominal: dict[int, TransmitterFile | None],
) -> NetworkObservations:
    """Observations from a live capture of the frame; ``nominal`` maps a transmitter id to
    the internal parameters known for it."""
    usable = [k for k, a in enumerate(result.averaged) if a.usable_count > 0]
    if len(usable) < 2:
        seen = ", ".join(f"transmitter {result.transmitter_ids[k]}" for k in usable) or "none"
        raise TooFewObservationsError(
            f"The frame was seen by fewer than two transmitters ({seen}); a network needs two "
            "or more.",
            "Check that the other transmitters run and that the frame's receivers face them, "
            "then capture again.",
        )
    ids = tuple(result.transmitter_ids[k] for k in usable)
    averaged = [result.averaged[k] for k in usable]
    angles = np.stack([a.angles for a in averaged])
    standard_errors = np.stack([a.standard_errors for a in averaged])
    names = tuple(f"T{tx}" for tx in ids)
    return NetworkObservations(
        source="live",
        description=(
            f"Live capture {result.captured_utc}: {len(ids)} transmitters, "
            f"{len(result.receiver_ids)} receivers, {result.duration_s:g} s, "
            f"{len(result.events):,} sweep events."
        ),
        transmitter_names=names,
        transmitter_ids=ids,
        nominal=tuple(nominal.get(tx) for tx in ids),
        receiver_names=tuple(result.receiver_names),
        receiver_channels=tuple(result.receiver_ids),
        angles=angles,
        standard_errors=standard_errors,
        frame=None if frame is None else frame.positions.copy(),
        frame_sigma=0.0 if frame is None else frame.position_sigma,
        capture=result,
    )

"""Realistic projects for the project-file tests, and a deep comparison of records."""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping

import numpy as np
import pytest

from core.capture.events import EventBlock
from core.docking.control_points import ControlPointSet
from core.docking.transform import Helmert, rotation_from_angles
from core.instruments.array import ReceiverArray
from core.network import network_problem
from core.project import model, records
from core.project.codecs import PACK_ATTR, TAG_ATTR, write_text_attribute
from core.project.rawevents import RawEvents
from core.project.solve import solve_point, solve_posture
from core.scenes.seed000 import (
    seed000_array,
    seed000_nest_postures,
    seed000_transmitter,
    simulate_sweep_events,
)
from core.scenes.seed001 import hall_network
from core.station.probe import calibrate_probe

SIGMA = 1e-5


def build_project(
    rng: np.random.Generator,
    *,
    points: int = 2,
    postures: int = 2,
    revolutions: int = 50,
    spool=None,
    user: str = "tester",
    calibrate: bool = True,
) -> model.Project:
    """The seed-000 scene, solved the way the program solves it: Table 1 transmitter,
    Table 2 array, simulated raw sweep events (10 ns jitter) for each posture, averaged and
    resected by :func:`core.project.solve.solve_posture`; a probe calibration from the four
    Table 3 postures on one nest; points from those postures, combined; a docking and a
    small network calibration."""
    tx = seed000_transmitter()
    array = seed000_array(position_sigma=0.02)
    _, poses = seed000_nest_postures()
    project = model.Project.new(
        records.Metadata(
            "Hall 3 — Kalibrierung",
            "Werft Süd, Dock 2",
            "A. Surveyor",
            (
                records.Instrument("transmitter", "RL-200", "TX-0042"),
                records.Instrument("total station", "TS16", "1234567"),
            ),
            "Wind 3 m/s, 14 °C.",
        ),
        user=user,
        spool=spool,
    )
    tx_record = project.add_transmitter(
        tx,
        "factory file",
        source_file="tx0042.json",
        source_sha256="ab" * 32,
        uncertainty=records.ParameterUncertainty(
            ("phi1", "phi2", "theta_off", "delta_z"), np.diag([1e-10, 1e-10, 4e-10, 0.01])
        ),
        serial="TX-0042",
    )
    array_record = project.add_array(array, receiver_ids=tuple(range(10, 16)), serial="ARR-7")
    settings = records.SolveSettings(averaging={"min_revolutions": 5})

    def capture(pose, label):
        events = simulate_sweep_events(
            tx,
            pose.apply(array.positions),
            rng,
            revolutions=revolutions,
            receiver_ids=array_record.receiver_ids,
        )
        block = EventBlock(events, 100e6, "simulator", {"label": label})
        current = project.state.arrays[array_record.id]
        solved = solve_posture(block, tx_record, current, settings)
        return project.new_posture(
            transmitter_id=tx_record.id,
            array_id=array_record.id,
            events=block,
            settings=settings,
            averaged=solved.averaged,
            resection=solved.resection,
            label=label,
        )

    if calibrate:
        calibration_postures = [capture(pose, f"nest {j + 1}") for j, pose in enumerate(poses)]
        calibration = calibrate_probe(
            [p.resection for p in calibration_postures], tx=tx, array=array
        )
        calibrated = ReceiverArray.from_measured(
            array.positions, calibration.offset, array.names, position_sigma=0.02
        )
        project.set_probe_calibration(
            array_record.id, calibration, calibration_postures, calibrated_array=calibrated
        )
    for k in range(points):
        point = project.add_point(f"N{k + 1}", description=f"nest {k + 1}")
        for j in range(postures):
            project.add_posture(point.id, capture(poses[(k + j) % len(poses)], f"posture {j + 1}"))
        estimate = solve_point(project.state, point.id)
        project.set_point_estimate(point.id, estimate)
    if points:
        add_docking(project, rng)
        add_network(project, rng)
    return project


HALL_SEED = 5


def add_network(project: model.Project, rng: np.random.Generator) -> records.NetworkRecord:
    """A small simulated hall (3 transmitters, 6 scale bars) calibrated by least squares."""
    # The hall's layout from its own seed: some random layouts leave a transmitter seeing
    # too few receivers (a determinacy error, rightly), which is not what this fixture tests.
    hall = hall_network(np.random.default_rng(HALL_SEED), transmitters=3, bars=6)
    problem = network_problem(
        [s.transmitter for s in hall.stations],
        hall.angles(rng, sigma=SIGMA),
        sigma=SIGMA,
        distances=hall.distances,
        internal="none",
    )
    return project.add_network(
        problem, settings=records.NetworkSettings({"max_evaluations": 100}), label="hall"
    )


def add_docking(project: model.Project, rng: np.random.Generator) -> records.DockingRecord:
    """Control points of a total station (000 Table 5's transform, 0.5 mm noise) and the
    transmitter-frame points docked to them, one of them a check point."""
    site_from_tx = Helmert(
        rotation_from_angles([-0.024, -0.028, 0.889], "position_vector"),
        [113526.6, 97152.5, 8704.9],
        0.9988,
    )
    ids = tuple(f"CP{k}" for k in range(1, 7))
    tx_points = np.column_stack(
        [rng.uniform(-20000, 20000, 6), rng.uniform(-20000, 20000, 6), rng.uniform(-2000, 2000, 6)]
    )
    cov = np.broadcast_to(np.diag([0.5, 0.5, 0.5]) ** 2, (6, 3, 3))
    site = site_from_tx.apply(tx_points) + rng.normal(scale=0.5, size=(6, 3))
    measured = tx_points + rng.normal(scale=0.5, size=(6, 3))
    cps = project.add_control_points(
        ControlPointSet(ids, site, covariance=cov),
        source_file="site_survey.gsi",
        source_sha256="cd" * 32,
    )
    source = ControlPointSet(ids, measured, frame="tx", covariance=cov)
    return project.add_docking(
        cps.id,
        source,
        use={"CP6": "check"},
        settings=records.DockingSettings(options={"leave_one_out": True}),
        label="morning",
    )


def raw_block(rng: np.random.Generator, revolutions: int = 20) -> EventBlock:
    tx = seed000_transmitter()
    array = seed000_array()
    _, poses = seed000_nest_postures()
    points = poses[0].apply(array.positions)
    events = simulate_sweep_events(tx, points, rng, revolutions=revolutions)
    return EventBlock(events, 100e6, "simulator")


def assert_same(a, b, where: str = "", *, rtol: float = 0.0) -> None:
    """Deep equality of records: arrays bit for bit (NaN equal) — or to ``rtol`` for
    results solved again —, raw events by content."""
    if isinstance(a, RawEvents) or isinstance(b, RawEvents):
        assert isinstance(a, RawEvents)
        assert isinstance(b, RawEvents), where
        for name in ("block_id", "count", "tick_hz", "source", "metadata"):
            assert getattr(a, name) == getattr(b, name), f"{where}.{name}"
        ea, eb = a.load().events, b.load().events
        assert ea.dtype == eb.dtype, where
        assert ea.tobytes() == eb.tobytes(), f"{where}: raw events differ"
        return
    if dataclasses.is_dataclass(a) and not isinstance(a, type):
        assert type(a) is type(b), f"{where}: {type(a).__name__} vs {type(b).__name__}"
        for f in dataclasses.fields(a):
            assert_same(getattr(a, f.name), getattr(b, f.name), f"{where}.{f.name}", rtol=rtol)
        return
    if isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray), where
        assert a.dtype == b.dtype, f"{where}: {a.dtype} vs {b.dtype}"
        assert a.shape == b.shape, where
        if a.dtype.names:
            assert a.tobytes() == b.tobytes(), where
        elif rtol and a.dtype.kind == "f":
            np.testing.assert_allclose(a, b, rtol=rtol, atol=0, equal_nan=True, err_msg=where)
        else:
            np.testing.assert_array_equal(a, b, err_msg=where)
        return
    if isinstance(a, Mapping):
        assert isinstance(b, Mapping), where
        assert list(a) == list(b), f"{where}: keys {list(a)} vs {list(b)}"
        for key in a:
            assert_same(a[key], b[key], f"{where}[{key!r}]", rtol=rtol)
        return
    if isinstance(a, (tuple, list)):
        assert type(a) is type(b), f"{where}: {type(a).__name__} vs {type(b).__name__}"
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_same(x, y, f"{where}[{i}]", rtol=rtol)
        return
    numbers = (int, float, np.integer, np.floating)
    if isinstance(a, numbers) and not isinstance(a, (bool, np.bool_)):
        # A numpy scalar comes back as the Python number it equals.
        assert isinstance(b, numbers), f"{where}: {type(a).__name__} vs {type(b).__name__}"
        assert isinstance(b, (float, np.floating)) == isinstance(a, (float, np.floating)), where
        if np.isnan(a):
            assert np.isnan(b), where
        elif rtol:
            assert a == pytest.approx(b, rel=rtol, abs=0), where
        else:
            assert a == b, f"{where}: {a!r} vs {b!r}"
        return
    if isinstance(a, (bool, np.bool_)):
        assert isinstance(b, (bool, np.bool_)), where
        assert bool(a) == bool(b), where
        return
    assert type(a) is type(b), f"{where}: {type(a).__name__} vs {type(b).__name__}"
    assert a == b, f"{where}: {a!r} vs {b!r}"


def assert_same_state(a: records.ProjectState, b: records.ProjectState) -> None:
    """Equal content; the log and revision included, file locations of events excluded."""
    for name in ("project_id", "created_utc", "metadata", *records.COLLECTIONS, "log", "revision"):
        assert_same(getattr(a, name), getattr(b, name), name)


def tag_of(node) -> dict:
    """The JSON description of an HDF5 object written by the codec."""
    return json.loads(node.attrs[TAG_ATTR].decode("utf-8"))


def edit_tag(node, change) -> None:
    """Rewrite an object's description, as damage or a newer program would."""
    tag = tag_of(node)
    change(tag)
    write_text_attribute(node, TAG_ATTR, json.dumps(tag))


def edit_pack(node, key: str, value) -> None:
    """Rewrite one of an object's packed arrays (``"resection/translation"``), as damage would."""
    pack = node.attrs[PACK_ATTR].copy()
    pack[key] = value
    del node.attrs[PACK_ATTR]
    node.attrs.create(PACK_ATTR, pack)


def text(value) -> str:
    return value.decode("utf-8") if isinstance(value, bytes) else str(value)

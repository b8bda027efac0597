"""Saved projects for the report tests: the 000 Table 6 docking, a troubled day (a rejected
docking point, a failing check point, an excluded posture) and hostile user text."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from core.docking.control_points import ControlPointSet
from core.project import model, records, store
from core.project.solve import solve_point
from core.scenes.seed000 import SEED000_TABLE6_RTS, seed000_site_from_tx
from tests.core.project.fixtures import build_project

# 000 Table 6's transformed (RASS) coordinates, as tests/core/docking/test_estimate.py has them.
TABLE6_RASS = np.array(
    [
        [106367.0, 103595.5, 10063.5],
        [106168.2, 105441.4, 10059.2],
        [106157.0, 106283.6, 10073.1],
        [108043.9, 108592.6, 10090.3],
        [109666.8, 107225.2, 10098.8],
        [108027.4, 105479.0, 10088.4],
        [112323.1, 104220.1, 10081.2],
        [122829.8, 93401.4, 10025.6],
        [126276.8, 96201.4, 10099.4],
        [110702.4, 102477.9, 10059.4],
        [110462.9, 105180.7, 10085.7],
    ]
)
TABLE6_RTS = np.array(SEED000_TABLE6_RTS)
# The paper's printed DX, DY, DZ, ΔL and its average row.
TABLE6_DIFFERENCES = np.array(
    [
        [0.8, 1.5, -1.6, 2.3],
        [-1.5, 1.9, 1.6, 2.9],
        [-0.7, 1.5, -2.1, 2.7],
        [2.0, 2.5, 1.9, 3.7],
        [0.9, -2.8, -0.9, 3.1],
        [-0.6, 1.6, -2.0, 2.6],
        [-1.3, 1.1, -1.8, 2.5],
        [0.0, 0.8, 1.0, 1.3],
        [1.9, 2.4, -2.4, 3.9],
        [1.7, 0.6, 1.8, 2.5],
        [1.2, -1.7, -1.2, 2.5],
    ]
)
TABLE6_AVERAGE = np.array([0.4, 0.8, -0.5, 2.7])

HOSTILE_NAMES = (
    "<b>bold</b> & <script>alert(1)</script> ]]>",
    "W" * 10_000,
    "נקודה שלום 7",
    "P\x00Q\u202eevil",
)


def accept(project: model.Project, docking: records.DockingRecord) -> None:
    """Accept ``docking`` as the Docking page does: its label becomes "accepted"."""
    for record in project.state.dockings.values():
        label = "accepted" if record.id == docking.id else ""
        if label != record.label:
            project.replace_record("dockings", replace(record, label=label), "accept docking")


def save(project: model.Project, path) -> object:
    store.create_project(path, project).close()
    return path


def table6_project(path, accepted: bool = True):
    """Three exact docking points and the 11 check points of 000 Table 6: the RASS points
    put into the transmitter frame through the inverse of Table 5."""
    project = model.Project.new(records.Metadata("000 Table 6", "Xiong & Bai 2020", "paper"))
    docking_site = np.array(
        [[104000.0, 101000.0, 10050.0], [124000.0, 95000.0, 10030.0], [112000.0, 109500.0, 10110.0]]
    )
    ids = ("A", "B", "C", *(str(k) for k in range(1, 12)))
    control = project.add_control_points(
        ControlPointSet(ids, np.vstack([docking_site, TABLE6_RTS])),
        source_file="control_points_000_table6.csv",
    )
    tx = seed000_site_from_tx().inverse().apply(np.vstack([docking_site, TABLE6_RASS]))
    docking = project.add_docking(
        control.id,
        ControlPointSet(ids, tx, frame="tx"),
        use={i: "check" for i in ids[3:]},
    )
    if accepted:
        accept(project, docking)
    return save(project, path)


def troubled_project(path, rng=None):
    """A measured day with trouble: point N1 has an excluded posture; the accepted docking
    was solved robustly and rejected CP3 (a 40 mm blunder), and check point CP8 is 25 mm
    off its total-station coordinates."""
    rng = rng or np.random.default_rng(19)
    project = build_project(rng, points=2, postures=3)
    n1 = next(p for p in project.state.points.values() if p.name == "N1")
    project.set_posture_excluded(n1.id, n1.postures[1].id, True)
    project.set_point_estimate(n1.id, solve_point(project.state, n1.id))  # as the GUI does
    site_from_tx = seed000_site_from_tx()
    ids = tuple(f"CP{k}" for k in range(1, 9))
    tx_points = np.column_stack(
        [rng.uniform(-20000, 20000, 8), rng.uniform(-20000, 20000, 8), rng.uniform(-2000, 2000, 8)]
    )
    cov = np.broadcast_to(np.eye(3) * 0.5**2, (8, 3, 3))
    site = site_from_tx.apply(tx_points) + rng.normal(scale=0.5, size=(8, 3))
    site[2] += [40.0, -10.0, 5.0]
    site[7] += [25.0, 0.0, 0.0]
    control = project.add_control_points(
        ControlPointSet(ids, site, covariance=cov), source_file="troubled.csv"
    )
    docking = project.add_docking(
        control.id,
        ControlPointSet(ids, tx_points, frame="tx", covariance=cov),
        use={"CP8": "check"},
        settings=records.DockingSettings(options={"robust": True, "leave_one_out": True}),
    )
    accept(project, docking)
    return save(project, path)


def hostile_project(path):
    """User text that tries to break the layout or inject markup, in the metadata, in the
    point names and in the control-point IDs."""
    project = build_project(np.random.default_rng(7), points=0, calibrate=False)
    project.set_metadata(
        project_name=HOSTILE_NAMES[0],
        site=HOSTILE_NAMES[2],
        operator='O\'Brien "the <i>surveyor</i>"',
        notes=HOSTILE_NAMES[1] + "\n" + HOSTILE_NAMES[3],
    )
    for name in HOSTILE_NAMES:
        project.add_point(name, description=name)
    rng = np.random.default_rng(8)
    site_from_tx = seed000_site_from_tx()
    ids = (*HOSTILE_NAMES, "plain-1", "plain-2")
    tx_points = np.column_stack(
        [rng.uniform(-9000, 9000, 6), rng.uniform(-9000, 9000, 6), rng.uniform(-900, 900, 6)]
    )
    site = site_from_tx.apply(tx_points) + rng.normal(scale=0.3, size=(6, 3))
    cov = np.broadcast_to(np.eye(3) * 0.3**2, (6, 3, 3))
    control = project.add_control_points(ControlPointSet(ids, site, covariance=cov))
    docking = project.add_docking(
        control.id,
        ControlPointSet(ids, tx_points, frame="tx", covariance=cov),
        use={"plain-2": "check"},
    )
    accept(project, docking)
    return save(project, path)

"""Solving from what a project file holds — the same functions at capture time and when a
saved project is reviewed, so that re-solving with the stored settings gives the stored
results (and re-solving with other settings shows what they change)."""

from __future__ import annotations

from core import helmert, network
from core.control_points import ControlPointSet
from core.project import model


def solve_docking(
    record: model.DockingRecord,
    control_points: ControlPointSet,
    settings: model.DockingSettings | None = None,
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


def solve_network(record: model.NetworkRecord, settings: model.NetworkSettings | None = None):
    """The network calibration of ``record``'s problem with ``settings`` (default: the
    record's own; the seed is stored, so a PSO run is repeated exactly)."""
    settings = settings or record.settings
    return network.calibrate_network(record.problem, **dict(settings.options))

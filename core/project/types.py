"""Every type a project file may hold, with its stored name and version.

Adding a result type to the format is one line here plus a round-trip test. Bump a type's
version when its fields change and give the upgrade from the old field dict; a field added
*with a default* needs no upgrade (older files simply lack it).
"""

from __future__ import annotations

from core import network
from core.capture import AveragedAngles
from core.capture.events import EventBlock
from core.docking import control_points
from core.docking import estimate as helmert
from core.docking import transform as helmert_transform
from core.instruments.array import ReceiverArray
from core.instruments.transmitter import Transmitter
from core.network import determinacy, stations
from core.network import model as network_model
from core.project import records
from core.project.codecs import register
from core.project.rawevents import RawEvents  # noqa: F401 — registers itself (streamed)
from core.station.postures import PostureSet
from core.station.probe import ProbeCalibration
from core.station.resection import ResectionResult

# Array shapes as the types document them; checked when a file is read (a reshaped array
# is a problem at open, not a crash in a later computation). "n": receivers, "m": postures.
_PER_RECEIVER_ANGLES = ("n", 2)
RESECTION_SHAPES = {
    "rotation": (3, 3),
    "translation": (3,),
    "covariance": (6, 6),
    "covariance_apriori": (6, 6),
    "residuals": _PER_RECEIVER_ANGLES,
    "residuals_mm": _PER_RECEIVER_ANGLES,
    "normalized_residuals": _PER_RECEIVER_ANGLES,
    "gross_errors": ("n",),
    "used": ("n",),
    "sigma": _PER_RECEIVER_ANGLES,
}
AVERAGED_SHAPES = {
    **dict.fromkeys(
        ("angles", "std", "standard_errors", "used", "rejected", "missing", "drift"),
        _PER_RECEIVER_ANGLES,
    ),
    "drift_standard_errors": _PER_RECEIVER_ANGLES,
    "usable": ("n",),
    "longest_blocked_s": ("n",),
}
PROBE_SHAPES = {
    "offset": (3,),
    "pivot": (3,),
    "covariance": (6, 6),
    "residuals": ("m", 3),
    "residual_norms": ("m",),
}

# Foundation types (core/).
register(Transmitter, "fieldcal.Transmitter", 1)
register(ReceiverArray, "fieldcal.ReceiverArray", 1)
register(ResectionResult, "fieldcal.ResectionResult", 1, shapes=RESECTION_SHAPES)
register(EventBlock, "fieldcal.EventBlock", 1)

# Measurement workflow (issue 3: core/capture/, core/station/probe.py, core/station/postures.py).
register(AveragedAngles, "fieldcal.AveragedAngles", 1, shapes=AVERAGED_SHAPES)
register(ProbeCalibration, "fieldcal.ProbeCalibration", 1, shapes=PROBE_SHAPES)
register(PostureSet, "fieldcal.PostureSet", 1)

# Total-station docking (issue 4: core/docking/control_points.py, core/docking/estimate.py).
register(control_points.ImportIssue, "fieldcal.ImportIssue", 1, table=True)
register(control_points.ImportReport, "fieldcal.ImportReport", 1)
register(control_points.ControlPointSet, "fieldcal.ControlPointSet", 1)
register(helmert_transform.Helmert, "fieldcal.Helmert", 1)
register(helmert.CheckTable, "fieldcal.CheckTable", 1)
register(helmert.PointTable, "fieldcal.PointTable", 1)
register(helmert.LeaveOneOut, "fieldcal.LeaveOneOut", 1)
register(helmert.HelmertEstimate, "fieldcal.HelmertEstimate", 1)

# Multi-transmitter networks (issue 5: core/network/).
register(stations.Station, "fieldcal.Station", 1)
register(network_model.DistanceConstraint, "fieldcal.DistanceConstraint", 1, table=True)
register(network_model.KnownPoint, "fieldcal.KnownPoint", 1)
register(network.NetworkProblem, "fieldcal.NetworkProblem", 1)
register(determinacy.Determinacy, "fieldcal.Determinacy", 1)
register(network.PositioningCheck, "fieldcal.PositioningCheck", 1)
register(network.NetworkCalibration, "fieldcal.NetworkCalibration", 1)

# The project's own records (core/project/model.py).
register(records.Instrument, "fieldcal.Instrument", 1, table=True)
register(records.Metadata, "fieldcal.Metadata", 1)
register(records.ParameterUncertainty, "fieldcal.ParameterUncertainty", 1)
register(records.TransmitterRecord, "fieldcal.TransmitterRecord", 1)
register(records.SolveSettings, "fieldcal.SolveSettings", 1)
register(records.Posture, "fieldcal.Posture", 1)
register(records.ArrayRecord, "fieldcal.ArrayRecord", 1)
register(records.MeasuredPoint, "fieldcal.MeasuredPoint", 1)
register(records.ControlPointRecord, "fieldcal.ControlPointRecord", 1)
register(records.DockingSettings, "fieldcal.DockingSettings", 1)
register(records.DockingRecord, "fieldcal.DockingRecord", 1)
register(records.NetworkSettings, "fieldcal.NetworkSettings", 1)
register(records.NetworkRecord, "fieldcal.NetworkRecord", 1)
register(records.LogEntry, "fieldcal.LogEntry", 1, table=True)

"""Every type a project file may hold, with its stored name and version.

Adding a result type to the format is one line here plus a round-trip test. Bump a type's
version when its fields change and give the upgrade from the old field dict; a field added
*with a default* needs no upgrade (older files simply lack it).
"""

from __future__ import annotations

from core.array import ReceiverArray
from core.capture.events import EventBlock
from core.project import model
from core.project.codecs import register
from core.project.rawevents import RawEvents  # noqa: F401 — registers itself (streamed)
from core.resection import ResectionResult
from core.transmitter import Transmitter

# Foundation types (core/).
register(Transmitter, "fieldcal.Transmitter", 1)
register(ReceiverArray, "fieldcal.ReceiverArray", 1)
register(ResectionResult, "fieldcal.ResectionResult", 1)
register(EventBlock, "fieldcal.EventBlock", 1)

# The project's own records (core/project/model.py).
register(model.Instrument, "fieldcal.Instrument", 1, table=True)
register(model.Metadata, "fieldcal.Metadata", 1)
register(model.ParameterUncertainty, "fieldcal.ParameterUncertainty", 1)
register(model.TransmitterRecord, "fieldcal.TransmitterRecord", 1)
register(model.SolveSettings, "fieldcal.SolveSettings", 1)
register(model.Posture, "fieldcal.Posture", 1)
register(model.ArrayRecord, "fieldcal.ArrayRecord", 1)
register(model.MeasuredPoint, "fieldcal.MeasuredPoint", 1)
register(model.LogEntry, "fieldcal.LogEntry", 1, table=True)

"""The receiver hardware link: protocol, parser, serial transport, discovery.

Qt-free; the GUI runs a :class:`ReceiverLink` in a worker. The protocol is specified in
``docs/receiver-protocol.md``.
"""

from core.hardware.discovery import Match, PortCandidate, identify, list_receivers
from core.hardware.errors import (
    CommandRejectedError,
    DeviceTimeoutError,
    HardwareError,
    PortUnavailableError,
)
from core.hardware.parser import ParseResult, StreamParser
from core.hardware.transport import (
    DeviceRestarted,
    EventBatch,
    LinkGap,
    LinkState,
    LinkStatistics,
    MessageReceived,
    ReceiverLink,
    ReconnectPolicy,
    StateChanged,
    feed_capture,
)

__all__ = [
    "CommandRejectedError",
    "DeviceRestarted",
    "DeviceTimeoutError",
    "EventBatch",
    "HardwareError",
    "LinkGap",
    "LinkState",
    "LinkStatistics",
    "Match",
    "MessageReceived",
    "ParseResult",
    "PortCandidate",
    "PortUnavailableError",
    "ReceiverLink",
    "ReconnectPolicy",
    "StateChanged",
    "StreamParser",
    "feed_capture",
    "identify",
    "list_receivers",
]

"""Finding receivers among the serial ports (``serial.tools.list_ports``).

A FieldCal front end is recognised by its USB descriptors (docs/receiver-protocol.md,
"Recognising a receiver"): a known VID:PID *and* either a serial number starting with
``FCR`` or a manufacturer/product string naming FieldCal. Generic bridge IDs alone only make
a port a *possible* receiver — every FTDI cable has them. :func:`identify` settles it by
asking the device for its DEVICE_INFO.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from serial.tools import list_ports

import core.hardware.protocol as p
from core.hardware.transport import ReceiverLink


@dataclass(frozen=True)
class UsbIdentity:
    vid: int
    pid: int
    bridge: str
    serial_prefix: str = "FCR"
    name_contains: str | None = None  # manufacturer or product string, case-insensitive


KNOWN_RECEIVERS = (
    UsbIdentity(0x0483, 0x5740, "STM32 CDC-ACM (native USB front end)", name_contains="fieldcal"),
    UsbIdentity(0x0403, 0x6014, "FTDI FT232H (RS-422 front end)"),
    UsbIdentity(0x0403, 0x6001, "FTDI FT232R (RS-232 front end)"),
)


class Match(enum.IntEnum):
    """How sure we are that a port is a receiver; sorts best first when negated."""

    OTHER = 0  # a serial port, nothing says it is ours
    POSSIBLE = 1  # a bridge our receivers use, but not marked as ours
    RECEIVER = 2  # USB descriptors say FieldCal receiver


@dataclass(frozen=True)
class PortCandidate:
    device: str  # what to pass to ReceiverLink (e.g. /dev/ttyACM0, COM3)
    description: str
    match: Match
    reason: str  # why, for people
    vid: int | None = None
    pid: int | None = None
    serial_number: str | None = None
    manufacturer: str | None = None
    product: str | None = None
    location: str | None = None


def classify(port, identities=KNOWN_RECEIVERS) -> PortCandidate:
    """Classify one ``ListPortInfo`` (or anything with its attributes)."""
    vid = getattr(port, "vid", None)
    pid = getattr(port, "pid", None)
    serial_number = getattr(port, "serial_number", None)
    manufacturer = getattr(port, "manufacturer", None)
    product = getattr(port, "product", None)
    match, reason = Match.OTHER, "not a USB device our receivers use"
    for identity in identities:
        if (vid, pid) != (identity.vid, identity.pid):
            continue
        names = " ".join(s for s in (manufacturer, product) if s).lower()
        if serial_number and serial_number.upper().startswith(identity.serial_prefix):
            match, reason = Match.RECEIVER, f"{identity.bridge}, serial number {serial_number}"
        elif identity.name_contains and identity.name_contains in names:
            match, reason = Match.RECEIVER, f"{identity.bridge}, {manufacturer or product}"
        else:
            match = Match.POSSIBLE
            reason = f"{identity.bridge} without a FieldCal serial number; identify() to check"
        break
    return PortCandidate(
        device=port.device,
        description=getattr(port, "description", "") or "",
        match=match,
        reason=reason,
        vid=vid,
        pid=pid,
        serial_number=serial_number,
        manufacturer=manufacturer,
        product=product,
        location=getattr(port, "location", None),
    )


def list_receivers(
    *, include_other: bool = True, identities=KNOWN_RECEIVERS, ports=None
) -> list[PortCandidate]:
    """Serial ports, receivers first, then possible ones, then (optionally) the rest.

    ``ports`` overrides ``serial.tools.list_ports.comports()`` (tests, or a platform quirk).
    """
    found = [classify(port, identities) for port in (ports or list_ports.comports())]
    if not include_other:
        found = [c for c in found if c.match > Match.OTHER]
    return sorted(found, key=lambda c: (-c.match, c.device))


def identify(url: str, *, timeout_s: float = 1.0, baudrate: int = 921_600) -> p.DeviceInfo:
    """Open ``url``, ask for DEVICE_INFO, close. Raises PortUnavailableError when the port
    cannot be opened, DeviceTimeoutError when nothing on it speaks the receiver protocol."""
    link = ReceiverLink(url, baudrate=baudrate)
    try:
        link.open(wait_s=timeout_s)  # raises unless DEVICE_INFO arrived
        return link.device_info
    finally:
        link.close()

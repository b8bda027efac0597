"""Errors of the receiver link that a crew can cause and fix (see :mod:`core.errors`)."""

from __future__ import annotations

from core.errors import FieldCalError


class HardwareError(FieldCalError):
    """Base of the receiver-link errors."""


class PortUnavailableError(HardwareError):
    """The serial port cannot be opened or has gone away."""


class DeviceTimeoutError(HardwareError):
    """The port is open but the receiver does not answer."""


class CommandRejectedError(HardwareError):
    """The receiver answered a command with an error."""

    def __init__(self, message: str, hint: str | None = None, *, ack=None):
        super().__init__(message, hint)
        self.ack = ack

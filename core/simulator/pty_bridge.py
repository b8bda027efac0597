"""The device side of a simulated serial line: a pseudo-terminal or a TCP port on 127.0.0.1.

The host opens :attr:`url` with pyserial as it would a real port (a tty path, or
``socket://127.0.0.1:PORT``). :meth:`unplug` and :meth:`plug` pull and reconnect the
cable: a pty disappears (the host's reads fail with EIO, as with a USB device that is
unplugged) and comes back under the same path, through a symlink that is re-pointed; a TCP
port stops listening and listens again on the same number.

All I/O here is non-blocking; the simulator's loop polls it. Pseudo-terminals exist on Linux
and macOS only; on Windows use the TCP endpoint.
"""

from __future__ import annotations

import contextlib
import errno
import os
import socket
import tempfile

from core.hardware.errors import HardwareError


class PtyEndpoint:
    """A pseudo-terminal pair; the host opens the slave through a stable symlink."""

    def __init__(self, directory: str | None = None, name: str = "ttyFieldCalSim"):
        self._own_directory = directory is None
        self._directory = directory or tempfile.mkdtemp(prefix="fieldcal-sim-")
        self.path = os.path.join(self._directory, name)
        self._master: int | None = None
        self._slave: int | None = None
        self.connections = 0  # incremented at every (re)plug
        self.plug()

    @property
    def url(self) -> str:
        return self.path

    @property
    def plugged(self) -> bool:
        return self._master is not None

    def fileno(self) -> int | None:
        return self._master

    def plug(self) -> None:
        if self._master is not None:
            return
        try:
            import tty  # POSIX only: importing it on Windows fails (no termios)

            master, slave = os.openpty()
        except (ImportError, AttributeError, OSError) as error:
            raise HardwareError(
                f"This system cannot make a pseudo-terminal ({error}).",
                "Run the simulator on a TCP port instead: fieldcal simulate-device --tcp 0.",
            ) from error
        # Raw at once: with the default line discipline the slave would echo the device's
        # own bytes back to it and translate newlines inside binary frames.
        tty.setraw(slave)
        os.set_blocking(master, False)
        # The simulator keeps the slave open too, so that the pty lives on while the host
        # closes and reopens the port (a closed last slave makes the master read EIO).
        self._master, self._slave = master, slave
        staging = self.path + ".new"
        with contextlib.suppress(FileNotFoundError):
            os.unlink(staging)
        os.symlink(os.ttyname(slave), staging)
        os.replace(staging, self.path)
        self.connections += 1

    def unplug(self) -> None:
        if self._master is None:
            return
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self.path)
        os.close(self._master)
        os.close(self._slave)
        self._master = self._slave = None

    def poll(self) -> None:
        """Nothing to accept on a pty."""

    def read(self) -> bytes:
        if self._master is None:
            return b""
        try:
            return os.read(self._master, 65536)
        except BlockingIOError:
            return b""
        except OSError as error:
            if error.errno == errno.EIO:
                return b""
            raise

    def write(self, data) -> int:
        if self._master is None or not data:
            return 0
        try:
            return os.write(self._master, data)
        except BlockingIOError:
            return 0  # the host is not reading: the line is full

    def close(self) -> None:
        self.unplug()
        if self._own_directory:
            with contextlib.suppress(OSError):
                os.rmdir(self._directory)


class TcpEndpoint:
    """One host at a time on ``socket://127.0.0.1:port`` (loopback only, by design)."""

    def __init__(self, port: int = 0):
        self.port = port
        self._listener: socket.socket | None = None
        self._client: socket.socket | None = None
        self.connections = 0  # incremented at every accepted host
        self.plug()

    @property
    def url(self) -> str:
        return f"socket://127.0.0.1:{self.port}"

    @property
    def plugged(self) -> bool:
        return self._listener is not None

    @property
    def host_connected(self) -> bool:
        return self._client is not None

    def fileno(self) -> int | None:
        if self._client is not None:
            return self._client.fileno()
        return None if self._listener is None else self._listener.fileno()

    def plug(self) -> None:
        if self._listener is not None:
            return
        listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        listener.bind(("127.0.0.1", self.port))
        listener.listen(1)
        listener.setblocking(False)
        self.port = listener.getsockname()[1]
        self._listener = listener

    def unplug(self) -> None:
        self._drop_client()
        if self._listener is not None:
            self._listener.close()
            self._listener = None

    def poll(self) -> None:
        if self._client is not None or self._listener is None:
            return
        try:
            client, _ = self._listener.accept()
        except BlockingIOError:
            return
        client.setblocking(False)
        client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._client = client
        self.connections += 1

    def _drop_client(self) -> None:
        if self._client is None:
            return
        # Shut down before closing: a close with unread input would send RST, and an RST
        # makes the host's TCP discard data it has received but not yet read.
        with contextlib.suppress(OSError):
            self._client.shutdown(socket.SHUT_RDWR)
        self._client.close()
        self._client = None

    def read(self) -> bytes:
        if self._client is None:
            return b""
        try:
            data = self._client.recv(65536)
        except BlockingIOError:
            return b""
        except OSError:
            self._drop_client()
            return b""
        if not data:  # the host closed the port
            self._drop_client()
        return data

    def write(self, data) -> int:
        if self._client is None or not data:
            return 0
        try:
            return self._client.send(data)
        except BlockingIOError:
            return 0
        except OSError:
            self._drop_client()
            return 0

    def close(self) -> None:
        self.unplug()

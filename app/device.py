"""The receiver connection, run off the GUI thread.

:class:`DeviceController` owns a :class:`core.hardware.ReceiverLink` (and, for the demo, an
in-process :class:`core.hardware.SimulatedDevice`). A pump thread drains the link's queue
and hands every event batch, at once, to the active posture capture and to the raw-event
recorder; only summaries reach the GUI, throttled to ``ui_hz`` so that a 4 × 8 × 50 Hz
stream costs the event loop a few milliseconds per second.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from dataclasses import dataclass, replace

import numpy as np
from PySide6.QtCore import QObject, QTimer, Signal
from scipy.spatial.transform import Rotation

from core.capture import MISSING_TICK, PostureCapture
from core.errors import FieldCalError
from core.hardware import (
    DeviceRestarted,
    EventBatch,
    LinkGap,
    LinkState,
    MessageReceived,
    ReceiverLink,
    StateChanged,
    list_receivers,
)
from core.instruments.array import ReceiverArray
from core.instruments.transmitter import TWO_PI
from core.scenes.seed000 import demo_array_error
from core.simulator import SimulatedDevice, demo_scene
from core.station.live_poses import LiveInstrument, LivePoses

log = logging.getLogger(__name__)

#: How often the live pose thread resects what arrived (s): at most 4 resect_batch calls per
#: transmitter per second.
LIVE_POSE_INTERVAL_S = 0.25
#: The live poses' share of one core. A resect_batch call's cost is mostly fixed (12 epochs
#: cost ~1.5× one), so when batches cost more than this share (a loaded or slow laptop,
#: many transmitters) the thread waits longer and the next batches grow: every epoch is
#: still resected, a little later (bench/bench_live_poses.py).
LIVE_POSE_CPU_BUDGET = 0.04
LIVE_POSE_MAX_INTERVAL_S = 1.0


def pace_live_poses(
    live: LivePoses,
    stop: threading.Event,
    *,
    interval_s: float = LIVE_POSE_INTERVAL_S,
    cpu_budget: float | None = LIVE_POSE_CPU_BUDGET,
    max_interval_s: float = LIVE_POSE_MAX_INTERVAL_S,
) -> None:
    """The live pose thread: ``live.process()`` every ``interval_s`` or, when a batch costs
    more CPU than ``cpu_budget`` of one core allows, after ``cost / cpu_budget`` (at most
    ``max_interval_s``) — until ``stop`` is set. ``cpu_budget`` None: a fixed interval."""
    wait = interval_s
    cost = 0.0  # CPU s of a batch, smoothed over the last few
    while not stop.wait(wait):
        started = time.thread_time()
        try:
            live.process()
        except Exception:  # a bug must not kill the thread silently: log, go on
            log.exception("live poses failed")
        if cpu_budget is not None:
            cost = 0.7 * cost + 0.3 * (time.thread_time() - started)
            wait = min(max_interval_s, max(interval_s, cost / cpu_budget))


STATE_WORDS = {
    LinkState.CONNECTING: ("idle", "Connecting…"),
    LinkState.CONNECTED: ("good", "Connected"),
    LinkState.SILENT: ("warn", "Connected, but the receiver is silent"),
    LinkState.DISCONNECTED: ("bad", "Disconnected — retrying"),
    LinkState.CLOSED: ("idle", "Not connected"),
}


USER_DISCONNECTED = "Disconnect was pressed"
LOST_WORDS = {
    LinkState.DISCONNECTED: "the receiver's port is gone (unplugged, or the cable moved)",
    LinkState.SILENT: "the receiver went silent (no data from the port)",
}


@dataclass(frozen=True)
class LiveSample:
    """Scan angles of events received since the last update, for the live traces."""

    transmitter: np.ndarray  # (K,)
    receiver: np.ndarray  # (K,)
    time_s: np.ndarray  # (K,) strobe time, s
    theta: np.ndarray  # (K, 2) rad, NaN where a fan was missed
    quality: np.ndarray  # (K,)


@dataclass(frozen=True)
class LinkSummary:
    """What the connection page shows, polled at ``ui_hz``."""

    state: LinkState
    detail: str
    url: str
    events_per_s: float
    channel_rates: dict
    parse_errors: dict
    events_dropped: int
    reconnects: int
    gaps: int
    seconds_since_data: float
    device: str
    tick_hz: float | None


def live_angles(events: np.ndarray, tick_hz: float) -> LiveSample:
    """Per-event scan angles for display (not for solving: the capture does that robustly)."""
    t0 = events["t0"].astype(float)
    period = np.where(events["t0_next"] != MISSING_TICK, events["t0_next"] - events["t0"], np.nan)
    theta = np.full((len(events), 2), np.nan)
    for j, name in enumerate(("t1", "t2")):
        t = events[name]
        ok = (t != MISSING_TICK) & np.isfinite(period) & (period > 0)
        theta[ok, j] = np.mod(TWO_PI * (t[ok] - events["t0"][ok]) / period[ok], TWO_PI)
    return LiveSample(
        events["transmitter"].astype(int),
        events["receiver"].astype(int),
        t0 / tick_hz,
        theta,
        events["quality"].astype(int),
    )


@dataclass(frozen=True)
class LivePoseSetup:
    """What the live poses are resected with, in the crew's words."""

    array: ReceiverArray | None  # None: nothing is resected
    receiver_ids: tuple[int, ...]
    instruments: dict  # transmitter ID → LiveInstrument
    note: str  # one sentence for the page


def live_pose_setup(project_transmitter, project_array, simulated) -> LivePoseSetup:
    """Choose the instruments of the live poses.

    The array is the project's (what the crew holds), else the simulator's array file.
    Each channel is resected with the project's transmitter where the project defines that
    channel; when the simulator streams, its other transmitters are resected with the
    simulator's own model, and the page says so; on a real port a channel the project does
    not define is not resected at all (a pose from another transmitter's parameters would be
    wrong without saying so).

    ``simulated`` is None or (array, receiver_ids, {transmitter ID: Transmitter}).
    """
    if project_array is not None:
        array, ids = project_array.array, tuple(project_array.receiver_ids)
        array_source = "project's array"
    elif simulated is not None:
        array, ids = simulated[0], tuple(simulated[1])
        array_source = "simulator's array file"
    else:
        return LivePoseSetup(None, (), {}, "No live poses: the project has no receiver array.")
    instruments = {}
    if simulated is not None:
        for tx_id, model in simulated[2].items():
            instruments[tx_id] = LiveInstrument(
                model, f"simulator's model of transmitter {tx_id}, not the project's"
            )
    if project_transmitter is not None:
        channel = int(project_transmitter.channel)
        instruments[channel] = LiveInstrument(
            project_transmitter.transmitter, f"project's transmitter (channel {channel})"
        )
    note = f"Live poses of the probe point, every revolution, with the {array_source}"
    if not instruments:
        note += ": no transmitter is defined, so none is resected."
    elif simulated is None:
        note += " and the project's transmitter; other channels are not resected."
    else:
        note += "; each transmitter's source is named below."
    return LivePoseSetup(array, ids, instruments, note)


class DeviceController(QObject):
    """Connect, stream, feed captures; report state and statistics to the GUI thread."""

    state_changed = Signal(str, str, str)  # status (good/warn/bad/idle), headline, detail
    summary = Signal(object)  # LinkSummary
    live = Signal(object)  # LiveSample
    poses = Signal(object)  # core.station.live_poses.LivePoseState
    pose_setup = Signal(object)  # LivePoseSetup, when the live poses (re)start
    gap = Signal(float, float, str)  # host times and the reason
    error = Signal(object)  # a FieldCalError for the user
    # The link stopped delivering: why, in the crew's words ("Disconnect was pressed", "the
    # port is gone …", "the receiver went silent …"). A running capture stops on it.
    link_lost = Signal(str)

    def __init__(self, parent=None, ui_hz: float = 10.0):
        super().__init__(parent)
        self.link: ReceiverLink | None = None
        self.simulator: SimulatedDevice | None = None
        self._capture: PostureCapture | None = None
        self._capture_since_ticks: int | None = None
        self._capture_lock = threading.Lock()
        self._recorders: list = []
        self._pending: list[np.ndarray] = []
        self._pending_lock = threading.Lock()
        self._stop = threading.Event()
        self._pump: threading.Thread | None = None
        self.tick_hz: float | None = None
        self.last_state = LinkState.CLOSED
        # Live poses: resected on their own thread, handed to the pages on the timer.
        self.live_poses: LivePoses | None = None
        self._pose_thread: threading.Thread | None = None
        self._pose_stop = threading.Event()
        self._pose_lock = threading.Lock()  # (re)starts come from the GUI and worker threads
        self._pose_version = -1
        self._project_instruments = (None, None)  # TransmitterRecord, ArrayRecord
        self._simulated: tuple | None = None  # the simulator's array file and models
        self.setup: LivePoseSetup | None = None
        self.live_poses_enabled = True  # bench/bench_gui.py compares with them off
        self.timer = QTimer(self)
        self.timer.timeout.connect(self._publish)
        self.timer.start(int(1000 / ui_hz))

    # ------------------------------------------------------------------ ports
    @staticmethod
    def discover():
        """Serial ports with a description and whether they look like our receiver."""
        return list_receivers(include_other=True)

    @property
    def connected(self) -> bool:
        return self.link is not None and self.last_state in (LinkState.CONNECTED, LinkState.SILENT)

    def connect_url(self, url: str) -> None:
        """Open a port (``/dev/ttyACM0``, ``COM3``, ``socket://…``) and start streaming."""
        self._close_link()
        self._stop.clear()
        link = ReceiverLink(url)
        try:
            link.open(wait_s=3.0)
            info = link.query_info()
            self.tick_hz = float(info.tick_hz)
            link.start_streaming()
        except FieldCalError as error:
            link.close()
            self.state_changed.emit("bad", "Could not connect", str(error))
            self.error.emit(error)
            return
        self.link = link
        self.last_state = LinkState.CONNECTED
        self._pump = threading.Thread(target=self._run, name="fieldcal-device", daemon=True)
        self._pump.start()
        self._start_live_poses()
        self.state_changed.emit("good", "Connected", f"{info.model}, serial {info.serial_number}")

    def start_simulator(
        self, transmitters: int = 1, receivers: int = 6, posture: int = 0, **faults
    ):
        """The built-in simulated receiver (seed-000 scene) on a local TCP port."""
        self.disconnect()
        scene = demo_scene(transmitters, receivers, posture=posture)
        # The live poses use the array *file* (the scene's nominal array), as a crew would.
        self._simulated = (
            scene.array,
            scene.receiver_ids,
            {t.transmitter_id: t.model for t in scene.transmitters},
        )
        # A real day: the real receivers sit off the array file's coordinates by the
        # array's calibration error (one error, shared by every posture); the demo's array
        # file states that σ (resources/instruments/seed000_array.json).
        real = ReceiverArray(
            scene.array.positions + demo_array_error(len(scene.array)), scene.array.names
        )
        scene = replace(scene, array=real)
        self.simulator = SimulatedDevice(scene, "tcp", keep_log=False, seed=2020, **faults).start()
        self.connect_url(self.simulator.url)

    def disconnect(self) -> None:
        """Close the port and stop the built-in simulator, if it runs."""
        was_open = self.link is not None
        self._close_link()
        if self.simulator is not None:
            self.simulator.stop()
            self.simulator = None
        self._simulated = None
        if was_open:
            self.link_lost.emit(USER_DISCONNECTED)
            self.state_changed.emit("idle", "Not connected", "Disconnect was pressed.")

    def _close_link(self) -> None:
        with self._pose_lock:
            self._stop_live_poses()
        self._stop.set()
        if self._pump is not None:
            self._pump.join(2.0)
            self._pump = None
        if self.link is not None:
            with contextlib.suppress(FieldCalError):
                self.link.close()
            self.link = None
        self.last_state = LinkState.CLOSED

    # ------------------------------------------------------------------ live poses
    def set_project_instruments(self, transmitter_record, array_record) -> None:
        """The project's transmitter and array (records, or None): the live poses use them
        (see :func:`live_pose_setup`), from the next connection or now if one is open."""
        old_tx, old_array = self._project_instruments
        if transmitter_record is old_tx and array_record is old_array:  # records are immutable
            return
        self._project_instruments = (transmitter_record, array_record)
        if self.live_poses is not None:
            self._start_live_poses()

    def _start_live_poses(self) -> None:
        with self._pose_lock:
            setup = self._restart_live_poses()
        self.pose_setup.emit(setup)

    def _restart_live_poses(self) -> LivePoseSetup:
        self._stop_live_poses()
        setup = live_pose_setup(*self._project_instruments, self._simulated)
        if not self.live_poses_enabled:
            setup = replace(setup, array=None, note="Live poses are off.")
        self.setup = setup
        if setup.array is not None and self.tick_hz:
            self.live_poses = LivePoses(
                setup.array, setup.receiver_ids, self.tick_hz, setup.instruments
            )
            self._pose_stop = threading.Event()
            self._pose_thread = threading.Thread(
                target=pace_live_poses,
                args=(self.live_poses, self._pose_stop),
                name="fieldcal-live-poses",
                daemon=True,
            )
            self._pose_thread.start()
        self._pose_version = -1
        return setup

    def _stop_live_poses(self) -> None:
        """The thread ends within one interval; nobody waits for it (the GUI must not)."""
        self._pose_stop.set()
        self._pose_thread = None
        self.live_poses = None

    # ------------------------------------------------------------------ data flow
    def add_recorder(self, sink) -> None:
        """``sink(events)`` is called from the pump thread with every batch received."""
        self._recorders.append(sink)

    def remove_recorder(self, sink) -> None:
        if sink in self._recorders:
            self._recorders.remove(sink)

    def start_capture(self, capture: PostureCapture) -> None:
        """Feed ``capture`` with events whose strobe is after now (the array is in place)."""
        with self._capture_lock:
            self._capture = capture
            self._capture_since_ticks = self._device_now_ticks()

    def stop_capture(self) -> PostureCapture | None:
        """End the running capture; it gets no more events once this returns."""
        with self._capture_lock:
            capture, self._capture = self._capture, None
        return capture

    def _device_now_ticks(self) -> int | None:
        if self.simulator is not None:
            return self.simulator.now_ticks()
        return None  # a real front end: the first batch after now is taken as it comes

    def set_simulated_posture(self, world_from_array) -> None:
        """Demo only: move the simulated array (what a crew does by hand)."""
        if self.link is None:
            return
        rotvec = Rotation.from_matrix(world_from_array.rotation).as_rotvec()
        self.link.set_posture(rotvec, world_from_array.translation)

    def _run(self) -> None:
        link = self.link
        while not self._stop.is_set() and link is not None:
            try:
                item = link.get(timeout=0.05)
            except FieldCalError as error:  # the link was closed under us
                log.info("link pump stopped: %s", error)
                return
            if item is None:
                continue
            if isinstance(item, EventBatch):
                self.deliver(item.events)
            elif isinstance(item, LinkGap):
                with self._capture_lock:
                    if self._capture is not None:
                        self._capture.note_gap(item.start, item.end)
                self.gap.emit(item.start, item.end, item.reason)
            elif isinstance(item, DeviceRestarted):
                with self._capture_lock:
                    if self._capture is not None:
                        # The new boot's clock starts again near zero: the capture keeps
                        # only what follows (core.capture.live), and every event from now on
                        # belongs to it, whatever its ticks.
                        self._capture.note_restart(item.host_time)
                        self._capture_since_ticks = None
                live = self.live_poses
                if live is not None:
                    live.reset()  # its revolution counters begin again
                self.gap.emit(
                    item.host_time,
                    item.host_time,
                    f"the receiver restarted ({item.detail}); a running capture keeps only "
                    "what came after",
                )
            elif isinstance(item, StateChanged):
                self.last_state = item.state
                status, headline = STATE_WORDS.get(item.state, ("idle", str(item.state)))
                self.state_changed.emit(status, headline, item.detail)
                reason = LOST_WORDS.get(item.state)
                if reason is not None:
                    self.link_lost.emit(f"{reason} ({item.detail})" if item.detail else reason)
            elif isinstance(item, MessageReceived):
                pass  # status heartbeats show up in the statistics

    def deliver(self, events: np.ndarray) -> None:
        """One batch of sweep events as the reader hands it over: to the recorders, to the
        running capture (from its start on), and to the live traces. Called on the pump
        thread (and by the GUI benchmark, which feeds an hour of events faster than a
        device can)."""
        for sink in list(self._recorders):
            try:
                sink(events)
            except Exception:
                log.exception("raw-event recorder failed")
        # The capture is fed under the lock that stop_capture takes: once that returns, no
        # batch is still on its way in, so the events stored with the posture are exactly
        # the ones it averaged. Fed outside the lock, a batch could land between the solve's
        # average and its copy of the events, and the posture then no longer re-solved to
        # its stored numbers from its own raw events (a flaky workflow test).
        with self._capture_lock:
            capture = self._capture
            since = self._capture_since_ticks
            if capture is not None:
                chosen = events if since is None else events[events["t0"] >= since]
                if len(chosen):
                    capture.add(chosen)
        live = self.live_poses
        if live is not None:
            live.add(events)
        with self._pending_lock:
            self._pending.append(events)

    def _publish(self) -> None:
        """Timer on the GUI thread: hand the live traces and the statistics to the pages."""
        with self._pending_lock:
            pending, self._pending = self._pending, []
        if pending and self.tick_hz:
            self.live.emit(live_angles(np.concatenate(pending), self.tick_hz))
        live = self.live_poses
        if live is not None and live.version != self._pose_version:
            self._pose_version = live.version
            self.poses.emit(live.state())
        if self.link is None:
            return
        stats = self.link.statistics()
        info = stats.device_info
        self.summary.emit(
            LinkSummary(
                state=stats.state,
                detail=stats.detail,
                url=stats.url,
                events_per_s=stats.events_per_s,
                channel_rates=dict(stats.channel_rates),
                parse_errors=dict(stats.parse_errors),
                events_dropped=stats.events_dropped + stats.device_events_dropped,
                reconnects=stats.reconnects,
                gaps=len(stats.gaps),
                seconds_since_data=stats.seconds_since_data,
                device=f"{info.model} · {info.serial_number} · firmware {info.firmware}"
                if info
                else "",
                tick_hz=info.tick_hz if info else None,
            )
        )

    def shutdown(self) -> None:
        self.timer.stop()
        self.disconnect()
        time.sleep(0)

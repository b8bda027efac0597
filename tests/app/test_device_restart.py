"""A receiver that restarts during a capture: the capture is told, and keeps the new boot's
events whatever their ticks (issue 21 finding 6, carried into the GUI's link pump)."""

import threading

import numpy as np

from app.device import DeviceController
from core.capture.events import empty_events
from core.hardware import DeviceRestarted, EventBatch


class ScriptedLink:
    """Hands out the given items, then stops the pump."""

    def __init__(self, items, stop: threading.Event):
        self.items, self.stop = list(items), stop

    def get(self, timeout=None):
        if not self.items:
            self.stop.set()
            return None
        return self.items.pop(0)


class RecordingCapture:
    def __init__(self):
        self.restarts, self.events = [], []

    def note_restart(self, host_time):
        self.restarts.append(host_time)

    def add(self, events):
        self.events.append(events)

    def is_complete(self):
        return False


def test_a_restart_reaches_the_running_capture_and_its_new_boot_events_are_kept(qtbot):
    device = DeviceController()
    capture = RecordingCapture()
    device._capture = capture
    device._capture_since_ticks = 10**9  # the capture began late in the first boot
    new_boot = empty_events(4)
    new_boot["t0"] = np.arange(4) * 1000  # the new boot's clock starts again near zero
    gaps = []
    device.gap.connect(lambda start, end, reason: gaps.append(reason))
    device.link = ScriptedLink(
        [DeviceRestarted(12.5, "boot 1 → 2", 2), EventBatch(new_boot, 12.6)], device._stop
    )
    device._run()
    assert capture.restarts == [12.5]
    assert sum(len(e) for e in capture.events) == 4
    assert any("restarted" in g for g in gaps)


class SlowCapture(RecordingCapture):
    """A capture whose add is still running when the GUI stops it."""

    def __init__(self):
        super().__init__()
        self.entered = threading.Event()

    def add(self, events):
        self.entered.set()
        threading.Event().wait(0.3)
        super().add(events)


def test_a_stopped_capture_gets_no_batch_that_was_on_its_way_in(qtbot):
    """A batch the pump had begun to hand over when the capture was stopped lands before
    stop_capture returns, never after: the posture's solve then averages and stores the
    same events, and it re-solves to its stored numbers from them."""
    device = DeviceController()
    capture = SlowCapture()
    device.start_capture(capture)
    pump = threading.Thread(target=device.deliver, args=(empty_events(5),))
    pump.start()
    assert capture.entered.wait(5.0)
    assert device.stop_capture() is capture
    stored = sum(len(e) for e in capture.events)  # what the solve would average and keep
    pump.join()
    assert sum(len(e) for e in capture.events) == stored == 5
    device.deliver(empty_events(3))  # after the stop: not the capture's
    assert sum(len(e) for e in capture.events) == 5

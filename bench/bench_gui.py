"""GUI responsiveness while streaming, and memory over a long capture (issue 9).

Run: ``QT_QPA_PLATFORM=offscreen .venv/bin/python bench/bench_gui.py`` (``--quick`` for a
short run). Prints two tables and writes ``bench/results/gui.json``.

1. Event-loop latency. The main window on the Receivers page (live traces of every
   receiver, rates, signal, and since issue 22 the live pose scatter of every transmitter)
   while the built-in simulator streams 4 transmitters × 8 receivers × 50 Hz in real time.
   A 10 ms probe timer on the GUI thread records how late each tick fires; p50 / p95 / max
   over the run. Rows, measured in the same run and interleaved round by round so that the
   machine's load falls on them alike: nothing connected; the baseline commit's app with
   traces only (``--baseline``, default the merge base with main, run from a ``git archive``
   of it in a subprocess); this tree with the live poses off (traces only); and this tree
   with traces and the pose scatter. The window is tall enough (1366 × 1600) that every plot
   of the page is on screen and painted. Target (issue 22): p95 ≤ 16 ms, max ≤ 50 ms.
2. Memory over a long capture. The same window, on the Probe page with its live checks,
   captures one posture while the simulator delivers an hour of 4 × 8 × 50 Hz events
   (5.76 million) faster than real time; the posture is then kept in a project as the GUI
   keeps it (raw events spooled to disk) and the project saved. The process's resident
   memory is sampled throughout. Target: it stays below 1 GB.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import subprocess
import sys
import tempfile
import time

import numpy as np

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")

from PySide6.QtCore import QElapsedTimer, QEventLoop, QTimer
from PySide6.QtWidgets import QApplication

from app.gui import build_app
from app.main_window import MainWindow
from app.session import Session
from core.capture import EventBlock, PostureCapture
from core.instruments.files import read_array_file, read_transmitter_file
from core.simulator.device import demo_scene

TRANSMITTERS, RECEIVERS, RATE_HZ = 4, 8, 50.0
PROBE_MS = 10
LATENCY_WINDOW = (1366, 1600)  # the whole Receivers page on screen
RESOURCES = pathlib.Path(__file__).resolve().parents[1] / "resources"
RESULTS = pathlib.Path(__file__).resolve().parent / "results"


def rss_mb() -> tuple[float, float]:
    """(current, peak) resident set size of this process, MB."""
    values = {}
    for line in pathlib.Path("/proc/self/status").read_text().splitlines():
        key, _, rest = line.partition(":")
        if key in ("VmRSS", "VmHWM"):
            values[key] = float(rest.split()[0]) / 1024.0
    return values["VmRSS"], values["VmHWM"]


def pump(seconds: float, every=None) -> None:
    """Run the event loop for ``seconds``, calling ``every()`` about once a second."""
    end = time.monotonic() + seconds
    next_call = time.monotonic() + 1.0
    while time.monotonic() < end:
        QApplication.processEvents()
        time.sleep(0.001)
        if every is not None and time.monotonic() >= next_call:
            every()
            next_call += 1.0


class LatencyProbe:
    """How late a PROBE_MS timer on the GUI thread fires."""

    def __init__(self):
        self.timer = QTimer()
        self.timer.setInterval(PROBE_MS)
        self.clock = QElapsedTimer()
        self.lateness: list[float] = []
        self.timer.timeout.connect(self._tick)

    def start(self) -> None:
        self.lateness.clear()
        self.clock.start()
        self.timer.start()

    def stop(self) -> np.ndarray:
        self.timer.stop()
        return np.asarray(self.lateness)

    def _tick(self) -> None:
        elapsed = self.clock.restart()
        self.lateness.append(max(0.0, elapsed - PROBE_MS))


def run_loop(seconds: float) -> np.ndarray:
    """The event loop (``exec``) for ``seconds``, with the probe running."""
    probe = LatencyProbe()
    probe.start()
    loop = QEventLoop()  # not the application's: quitting that would close the window
    QTimer.singleShot(int(seconds * 1000), loop.quit)
    loop.exec()
    return probe.stop()


def summary(lateness: np.ndarray) -> dict:
    return {
        "ticks": len(lateness),
        "p50_ms": float(np.percentile(lateness, 50)),
        "p95_ms": float(np.percentile(lateness, 95)),
        "max_ms": float(np.max(lateness)),
    }


def new_window(size=(1366, 768)) -> MainWindow:
    window = MainWindow(Session(pathlib.Path(tempfile.mkdtemp(prefix="fieldcal-bench-"))))
    window.resize(*size)
    window.show()
    session = window.session
    session.new_project({"project_name": "GUI benchmark"})
    info = read_transmitter_file(RESOURCES / "instruments" / "seed000_transmitter.fctx.json")
    array = read_array_file(RESOURCES / "instruments" / "seed000_array.csv")
    session.set_transmitter(info, "factory file")
    session.set_array(array, tuple(range(len(array))))
    pump(1.0)
    return window


def wait_connected(window: MainWindow, timeout_s: float = 20.0) -> None:
    end = time.monotonic() + timeout_s
    while not window.device.connected:
        if time.monotonic() > end:
            raise SystemExit("the simulator did not connect")
        pump(0.1)


def streaming(window: MainWindow, seconds: float, live_poses: bool = True) -> dict:
    """Lateness (ms) of the probe ticks while the simulator streams, and the events' rate."""
    window.go_to(2)
    device = window.device
    device.live_poses_enabled = live_poses  # an attribute the baseline's app ignores
    device.start_simulator(TRANSMITTERS, RECEIVERS)
    wait_connected(window)
    pump(3.0)  # let the traces and the pose scatter fill
    lateness = run_loop(seconds)
    rate = device.link.statistics().events_per_s
    poses = getattr(window.connection_page, "poses", None)
    cells = len(poses.cells) if poses is not None and live_poses else 0
    device.disconnect()
    pump(0.5)
    return {"lateness": lateness.tolist(), "events_per_s": rate, "pose_plots": cells}


def baseline_tree(commit: str) -> pathlib.Path:
    """The baseline commit's files, with this benchmark beside them."""
    root = pathlib.Path(__file__).resolve().parents[1]
    tree = pathlib.Path(tempfile.mkdtemp(prefix="fieldcal-baseline-"))
    archive = subprocess.run(
        ["git", "-C", str(root), "archive", commit], check=True, capture_output=True
    ).stdout
    subprocess.run(["tar", "-x", "-C", str(tree)], input=archive, check=True)
    (tree / "bench" / "bench_gui_now.py").write_text(pathlib.Path(__file__).read_text())
    return tree


def baseline_streaming(tree: pathlib.Path, seconds: float, size) -> dict:
    """:func:`streaming` in a subprocess running the baseline's app."""
    out = tree / "streaming.json"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "bench.bench_gui_now",
            "--streaming-json",
            str(out),
            "--seconds",
            str(seconds),
            "--window",
            f"{size[0]}x{size[1]}",
        ],
        cwd=tree,
        check=True,
        env={**os.environ, "PYTHONPATH": str(tree), "QT_QPA_PLATFORM": "offscreen"},
        stderr=subprocess.DEVNULL,
    )
    return json.loads(out.read_text())


def latency(
    window: MainWindow, seconds: float, rounds: int, baseline: str | None, size=LATENCY_WINDOW
) -> dict:
    """Every row, interleaved round by round; ticks pooled over the rounds."""
    window.go_to(2)
    pump(0.5)
    tree = baseline_tree(baseline) if baseline else None
    rows = {"idle": [], "before": [], "traces": [], "poses": []}
    rates = []
    for _ in range(rounds):
        rows["idle"] += run_loop(seconds / 2).tolist()
        if tree is not None:
            rows["before"] += baseline_streaming(tree, seconds, size)["lateness"]
        for key, live_poses in (("traces", False), ("poses", True)):
            run = streaming(window, seconds, live_poses)
            rows[key] += run["lateness"]
            rates.append(run["events_per_s"])
            if live_poses and run["pose_plots"] != TRANSMITTERS:
                raise SystemExit(f"{run['pose_plots']} pose plots, not {TRANSMITTERS}")
    window.device.live_poses_enabled = True
    out = {k: summary(np.asarray(v)) for k, v in rows.items() if v}
    out.update(events_per_s=float(np.mean(rates)), rounds=rounds, baseline=baseline)
    return out


def hour_of_events(device_s: float, tick_hz: float):
    """Minutes of 4 × 8 × 50 Hz sweep events of the seed-000 scene, generated one minute at
    a time (as ``(events, seconds)``) so that the benchmark holds only what the app holds."""
    scene = demo_scene(TRANSMITTERS, RECEIVERS, rate_hz=RATE_HZ)
    rng = np.random.default_rng(9)
    minute = 60.0
    for m in range(int(np.ceil(device_s / minute))):
        seconds = min(minute, device_s - m * minute)
        parts = [
            scene.sweep_events(
                spec,
                rng,
                revolutions=round(seconds / spec.period_s),
                tick_hz=tick_hz,
                start_s=1.0 + m * minute,
                first_revolution=round(m * minute / spec.period_s),
            )
            for spec in scene.transmitters
        ]
        events = np.concatenate(parts)
        yield events[np.argsort(events["t0"], kind="stable")], seconds


def long_capture(window: MainWindow, device_hours: float) -> dict:
    """One posture captured over ``device_hours`` of events, then kept and saved."""
    window.go_to(3)
    pump(0.5)
    session, device = window.session, window.device
    array = session.array
    tick_hz = 100e6
    device.tick_hz = tick_hz  # as a connected front end reports it
    capture = PostureCapture(array.receiver_ids, tick_hz, 0, 3600.0 * device_hours)
    device.start_capture(capture)
    samples = []
    started = time.monotonic()

    def sample(count=None):
        count = samples[-1][1] if count is None else count
        samples.append((time.monotonic() - started, count, *rss_mb()))

    sample(0)
    for events, _seconds in hour_of_events(3600.0 * device_hours, tick_hz):
        # A second's worth per batch, as the reader thread would hand them over (it hands
        # them in 10 ms blocks; the batch size changes the Python overhead, not the memory).
        edges = np.searchsorted(events["t0"], events["t0"][0] + np.arange(1, 61) * tick_hz)
        for batch in np.split(events, edges):
            if len(batch):
                device.deliver(batch)
        pump(0.05)
        sample(capture.count)
    device.stop_capture()
    captured_s = time.monotonic() - started
    # Keep it as the GUI keeps a posture: its raw events go to the spool, then the file.
    project = session.project
    posture = project.new_posture(
        transmitter_id=session.transmitter.id,
        array_id=array.id,
        events=EventBlock(capture.events_view(), tick_hz, source="benchmark"),
    )
    event_count = capture.count
    del capture
    point = project.add_point("LONG")
    project.add_posture(point.id, posture)
    sample()
    path = pathlib.Path(tempfile.mkdtemp(prefix="fieldcal-bench-")) / "long.fieldcal"
    saving = time.monotonic()
    session.save(path)
    pump(0.5)
    while session.io.pending:
        pump(0.5, every=sample)
    saved_s = time.monotonic() - saving
    sample()
    rss = np.array([s[2] for s in samples])
    return {
        "device_hours": device_hours,
        "events": int(event_count),
        "captured_wall_s": captured_s,
        "save_s": saved_s,
        "rss_start_mb": float(rss[0]),
        "rss_max_mb": float(rss.max()),
        "peak_hwm_mb": float(samples[-1][3]),
        "file_mb": path.stat().st_size / 1e6,
        "samples": [list(map(float, s)) for s in samples[:: max(1, len(samples) // 60)]],
    }


def main() -> None:
    import faulthandler

    faulthandler.dump_traceback_later(1800, exit=True)  # a hung run, not a slow one
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="short runs (a check, not a result)")
    parser.add_argument(
        "--baseline",
        default=None,
        help="commit whose app gives the 'before' row (default: the merge base with main; "
        "'none' to skip it)",
    )
    parser.add_argument("--seconds", type=float, default=None, help="seconds per latency row")
    parser.add_argument("--rounds", type=int, default=None, help="latency rounds")
    parser.add_argument("--latency-only", action="store_true", help="skip the long capture")
    parser.add_argument(
        "--window",
        default=f"{LATENCY_WINDOW[0]}x{LATENCY_WINDOW[1]}",
        help="window size of the latency rows, WxH (1366x768: a laptop, the pose scatter "
        "then below the fold and not painted)",
    )
    parser.add_argument("--streaming-json", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    build_app([])
    size = tuple(int(v) for v in args.window.lower().split("x"))
    seconds = args.seconds or (6.0 if args.quick else 20.0)
    if args.streaming_json:  # one streaming row for another tree's benchmark (the baseline)
        window = new_window(size)
        out = streaming(window, seconds)
        pathlib.Path(args.streaming_json).write_text(json.dumps(out))
        window.device.shutdown()
        window.session.shutdown()
        return
    baseline = args.baseline
    if baseline is None:
        root = pathlib.Path(__file__).resolve().parents[1]
        baseline = subprocess.run(
            ["git", "-C", str(root), "merge-base", "HEAD", "main"],
            check=True,
            capture_output=True,
            text=True,
        ).stdout.strip()
    elif baseline == "none":
        baseline = None
    window = new_window(size)
    hours = 0.02 if args.quick else 1.0
    lat = latency(window, seconds, args.rounds or (1 if args.quick else 3), baseline, size)
    print(
        f"Event-loop latency, {PROBE_MS} ms probe timer on the GUI thread, window "
        f"{size[0]} × {size[1]}, {lat['rounds']} round(s) of "
        f"{seconds:g} s (target p95 ≤ 16 ms, max ≤ 50 ms)"
    )
    print(f"{'':<52}{'ticks':>8}{'p50 ms':>9}{'p95 ms':>9}{'max ms':>9}")
    rows = (
        ("idle, nothing connected", "idle"),
        (f"4 × 8 × 50 Hz, traces only (before: {str(baseline)[:8]})", "before"),
        ("4 × 8 × 50 Hz, traces only (now, live poses off)", "traces"),
        ("4 × 8 × 50 Hz, traces + pose scatter (now)", "poses"),
    )
    for name, key in rows:
        if key not in lat:
            continue
        s = lat[key]
        print(f"{name:<52}{s['ticks']:>8}{s['p50_ms']:>9.1f}{s['p95_ms']:>9.1f}{s['max_ms']:>9.1f}")
    print(f"events received while streaming: {lat['events_per_s']:,.0f} /s")
    if "before" in lat:
        b, n = lat["before"], lat["poses"]
        print(
            "now with the pose scatter against before: "
            f"p95 {n['p95_ms'] / max(b['p95_ms'], 1e-9):.2f}×, "
            f"max {n['max_ms'] / max(b['max_ms'], 1e-9):.2f}×"
        )
    if args.latency_only:
        window.device.shutdown()
        window.session.shutdown()
        return
    window.resize(1366, 768)
    mem = long_capture(window, hours)
    print()
    print(
        f"Memory over a long capture: {mem['device_hours']:g} h of 4 × 8 × 50 Hz events "
        "fed as fast as the GUI takes them (target < 1 GB)"
    )
    print(f"{'events captured':<34}{mem['events']:>14,}")
    print(f"{'wall time of the capture':<34}{mem['captured_wall_s']:>12.0f} s")
    print(f"{'resident memory at start':<34}{mem['rss_start_mb']:>11.0f} MB")
    print(f"{'resident memory, largest sample':<34}{mem['rss_max_mb']:>11.0f} MB")
    print(f"{'peak resident memory (VmHWM)':<34}{mem['peak_hwm_mb']:>11.0f} MB")
    print(f"{'saving the project':<34}{mem['save_s']:>12.0f} s")
    print(f"{'project file':<34}{mem['file_mb']:>11.0f} MB")
    if not args.quick:
        RESULTS.mkdir(exist_ok=True)
        out = {
            "machine": platform.platform(),
            "python": platform.python_version(),
            "latency": lat,
            "memory": mem,
        }
        (RESULTS / "gui.json").write_text(json.dumps(out, indent=2))
    window.device.shutdown()
    window.session.shutdown()


if __name__ == "__main__":
    main()

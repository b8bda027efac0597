"""The live pose trace's CPU cost (issue 22, part 3): target ≤ 5 % of one core.

Run: ``.venv/bin/python -m bench.bench_live_poses`` from the repository root (``--quick``:
short runs, a check rather than a result). Prints a table and writes
``bench/results/live_poses.json``.

The demo scene's 4 transmitters × 8 receivers × 50 Hz (the real receivers off the array file
by the demo's calibration error, as on a real day) are generated first, then streamed in real
time: a feeder hands each 10 ms block over as the receiver's reader thread does, and a
pipeline thread calls :meth:`core.station.live_poses.LivePoses.process` every batch
interval, as :class:`app.device.DeviceController` does. CPU is the process's user + system
time (``resource.getrusage``) over the run's wall time, so the feeder is counted too; the
first row streams with no pipeline at all, so that the pipeline's own share reads as the
difference, measured in the same run. ``thread CPU`` is the pipeline thread's own
``time.thread_time``.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import platform
import resource
import threading
import time
from dataclasses import replace

import numpy as np

from app.device import LIVE_POSE_CPU_BUDGET, LIVE_POSE_INTERVAL_S, pace_live_poses
from core.instruments.array import ReceiverArray
from core.scenes.seed000 import demo_array_error
from core.simulator.device import demo_scene
from core.station.live_poses import LiveInstrument, LivePoses

TRANSMITTERS, RECEIVERS, TICK_HZ = 4, 8, 100e6
BLOCK_S = 0.01
RESULTS = pathlib.Path(__file__).resolve().parent / "results"


def stream_events(seconds: float):
    """(events sorted by arrival, arrival times s, the array file, instruments)."""
    nominal = demo_scene(TRANSMITTERS, RECEIVERS)
    real = ReceiverArray(nominal.array.positions + demo_array_error(RECEIVERS), nominal.array.names)
    scene = replace(nominal, array=real)
    rng = np.random.default_rng(22)
    parts = [
        scene.sweep_events(spec, rng, revolutions=round(seconds / spec.period_s), tick_hz=TICK_HZ)
        for spec in scene.transmitters
    ]
    events = np.concatenate(parts)
    arrival = events["t0_next"] / TICK_HZ  # a revolution is sent once its next strobe is seen
    order = np.argsort(arrival, kind="stable")
    instruments = {
        s.transmitter_id: LiveInstrument(s.model, "simulator") for s in nominal.transmitters
    }
    return events[order], arrival[order], nominal.array, instruments


def cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def run(
    events, arrival, array, instruments, interval_s: float | None, budget=None, **options
) -> dict:
    """Stream the events in real time; with ``interval_s`` None no pipeline runs at all.
    ``budget``: the app's pacing (a share of one core), None for a fixed interval."""
    live = None
    if interval_s is not None:
        live = LivePoses(array, range(RECEIVERS), TICK_HZ, instruments, **options)
    stop = threading.Event()
    thread_cpu = [0.0]

    def pipeline():
        started = time.thread_time()
        pace_live_poses(live, stop, interval_s=interval_s, cpu_budget=budget)
        thread_cpu[0] = time.thread_time() - started

    edges = np.searchsorted(arrival, np.arange(arrival[0], arrival[-1] + BLOCK_S, BLOCK_S))
    worker = threading.Thread(target=pipeline) if live is not None else None
    wall0, cpu0 = time.perf_counter(), cpu_s()
    if worker is not None:
        worker.start()
    for k in range(len(edges) - 1):
        delay = wall0 + (k + 1) * BLOCK_S - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        block = events[edges[k] : edges[k + 1]]
        if live is not None and len(block):
            live.add(block)
    stop.set()
    if worker is not None:
        worker.join()
    wall, cpu = time.perf_counter() - wall0, cpu_s() - cpu0
    row = {
        "interval_s": interval_s,
        "budget": budget,
        "wall_s": wall,
        "cpu_pct": 100 * cpu / wall,
        **options,
    }
    if live is None:
        return row
    state = live.state()
    solved = sum(t.solved for t in state.traces)
    failed = sum(t.failed for t in state.traces)
    batches = np.asarray(state.batch_ms)
    row.update(
        thread_cpu_pct=100 * thread_cpu[0] / wall,
        poses_per_s=solved / wall,
        failed=failed,
        batches=state.batches,
        mean_interval_s=wall / max(1, state.batches),
        median_batch_ms=float(np.median(batches)) if len(batches) else float("nan"),
        p95_batch_ms=float(np.percentile(batches, 95)) if len(batches) else float("nan"),
        sigma_3d_mm=[t.sigma_3d_mm for t in state.traces],
    )
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="short runs (a check)")
    parser.add_argument("--seconds", type=float, default=None, help="seconds per row")
    args = parser.parse_args()
    seconds = args.seconds or (4.0 if args.quick else 20.0)
    events, arrival, array, instruments = stream_events(seconds + 0.5)
    paced = f"app: every ≥ {LIVE_POSE_INTERVAL_S:g} s, ≤ {100 * LIVE_POSE_CPU_BUDGET:g} % paced"
    configurations = [
        ("streaming only, no live poses", None, None, {}),
        ("batch every 0.1 s", 0.1, None, {}),
        ("batch every 0.25 s", 0.25, None, {}),
        ("batch every 0.5 s", 0.5, None, {}),
        (paced, LIVE_POSE_INTERVAL_S, LIVE_POSE_CPU_BUDGET, {}),
        ("every 0.25 s, resect_batch's tolerance 1e-10", 0.25, None, {"tolerance": 1e-10}),
    ]
    rows = []
    for name, interval, budget, options in configurations:
        row = run(events, arrival, array, instruments, interval, budget, **options)
        row["name"] = name
        rows.append(row)
    print(
        f"Live poses: {TRANSMITTERS} transmitters × {RECEIVERS} receivers × 50 Hz streamed "
        f"in real time, {seconds:g} s per row (target ≤ 5 % of one core)"
    )
    head = (
        f"{'':<46}{'CPU %':>7}{'thread %':>9}{'poses/s':>9}{'failed':>7}"
        f"{'every s':>8}{'batch ms p50':>13}{'p95':>7}"
    )
    print(head)
    base = rows[0]["cpu_pct"]
    for r in rows:
        if r["interval_s"] is None:
            print(
                f"{r['name']:<46}{r['cpu_pct']:>7.2f}"
                + "".join(f"{'—':>{w}}" for w in (9, 9, 7, 8, 13, 7))
            )
            continue
        print(
            f"{r['name']:<46}{r['cpu_pct']:>7.2f}{r['thread_cpu_pct']:>9.2f}"
            f"{r['poses_per_s']:>9.0f}{r['failed']:>7}{r['mean_interval_s']:>8.2f}"
            f"{r['median_batch_ms']:>13.2f}"
            f"{r['p95_batch_ms']:>7.2f}"
        )
    app, fixed, tight = rows[4], rows[2], rows[5]
    print(
        f"the app's pacing costs {app['cpu_pct'] - base:.2f} % of one core over streaming "
        f"alone (its thread: {app['thread_cpu_pct']:.2f} %); a fixed 0.25 s costs "
        f"{fixed['thread_cpu_pct'] / app['thread_cpu_pct']:.2f}× as much, and resect_batch's "
        f"default tolerance at 0.25 s {tight['thread_cpu_pct'] / fixed['thread_cpu_pct']:.2f}× "
        "the fixed 0.25 s"
    )
    print(
        "σ of the probe point per transmitter (mm, 3-D, last 10 s): "
        + ", ".join(f"{s:.3f}" for s in app["sigma_3d_mm"])
    )
    if not args.quick:
        RESULTS.mkdir(exist_ok=True)
        out = {"machine": platform.platform(), "python": platform.python_version(), "rows": rows}
        (RESULTS / "live_poses.json").write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()

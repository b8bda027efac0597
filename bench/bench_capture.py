"""Capture benchmark: averaging 2 s of sweep events, 8 receivers × 4 transmitters × 50 Hz;
and, with ``hour``, a live capture of an hour.

Run: ``.venv/bin/python bench/bench_capture.py``. Prints a table and writes
``bench/results/capture.json``. ``bench/bench_capture.py hour`` (issue 21) feeds an hour of
4 × 8 × 50 Hz to a live PostureCapture batch by batch and prints the cost per batch at the
start and at the end and the CPU for the hour, beside the whole-capture averaging the live
capture did before, timed in the same run; it writes ``bench/results/capture_hour.json``.

The target of issue 3 is well under 10 ms to average the
whole 2 s stream (all four transmitters). Variants are timed interleaved, call by call, so
that machine load affects them alike; the ratios are what to compare across machines. Each
call's CPU time is reported beside its wall time: on a shared machine the wall time also
counts the time spent waiting for a core.
"""

from __future__ import annotations

import json
import os
import pathlib
import platform
import time

import numpy as np

from core.capture import PostureCapture, average_sweeps
from core.capture.events import MISSING_TICK
from core.instruments.array import ReceiverArray
from core.instruments.transmitter import rot_z
from core.scenes.seed000 import (
    Pose,
    seed000_array,
    seed000_nest_postures,
    seed000_transmitter,
    simulate_sweep_events,
)

TICK_HZ = 100e6
RATE_HZ = 50.0
SECONDS = 2.0
TRANSMITTERS = 4
CALLS = 300
TARGET_MS = 10.0


def eight_receiver_array() -> ReceiverArray:
    base = seed000_array()
    extra = np.array([[150.0, 200.0, -600.0], [-250.0, 120.0, -300.0]])
    return ReceiverArray(np.vstack([base.positions, extra]), (*base.names, "P6", "P7"))


def stream(rng: np.random.Generator, *, junk: float = 0.0) -> np.ndarray:
    """2 s of events of 8 receivers from 4 transmitters, interleaved in order of arrival.

    Each transmitter sees the array from another side (the seed-000 posture turned about the
    vertical). ``junk`` is the fraction of events corrupted (negative times, crossings outside
    the revolution, missing strobes, period jumps).
    """
    tx = seed000_transmitter()
    array = eight_receiver_array()
    _, poses = seed000_nest_postures()
    chunks = []
    for t in range(TRANSMITTERS):
        turn = rot_z(np.array(t * np.pi / 2 + 0.1))
        pose = Pose(turn @ poses[0].rotation, turn @ poses[0].translation)
        events = simulate_sweep_events(
            tx,
            pose.apply(array.positions),
            rng,
            revolutions=round(SECONDS * RATE_HZ),
            period_s=1.0 / RATE_HZ * (1 + 0.01 * t),
            tick_hz=TICK_HZ,
            start_s=1.0 + 0.003 * t,
            transmitter_id=t,
            period_drift_ppm_per_s=2.0,
            dropout=0.01,
            gross_error_rate=0.005,
        )
        chunks.append(events)
    events = np.concatenate(chunks)
    events = events[np.argsort(events["host_time"], kind="stable")]
    if junk:
        bad = rng.random(len(events)) < junk
        kind = rng.integers(0, 4, size=len(events))
        events["t0"][bad & (kind == 0)] = -5
        events["t1"][bad & (kind == 1)] = events["t0_next"][bad & (kind == 1)] + 1000
        events["t0"][bad & (kind == 2)] = MISSING_TICK
        events["t0_next"][bad & (kind == 3)] += 40_000
    return events


def timed_ms(fn) -> tuple[float, float]:
    """Wall and CPU time of one call, ms. On a shared machine the wall time includes waiting
    for a core; the CPU time is what the call itself costs."""
    wall, cpu = time.perf_counter_ns(), time.process_time_ns()
    fn()
    return (time.perf_counter_ns() - wall) / 1e6, (time.process_time_ns() - cpu) / 1e6


def main() -> None:
    rng = np.random.default_rng(3)
    ids = list(range(8))
    clean = stream(rng)
    dirty = stream(rng, junk=0.05)

    def average_all(events, **options):
        return [average_sweeps(events, TICK_HZ, ids, t, **options) for t in range(TRANSMITTERS)]

    def live(events):
        captures = [PostureCapture(ids, TICK_HZ, t) for t in range(TRANSMITTERS)]
        for chunk in np.array_split(events, 100):  # 100 chunks of ~20 ms each
            for capture in captures:
                capture.add(chunk)
        for capture in captures:
            capture.gates()
            capture.result()

    variants = {
        "average_sweeps × 4 transmitters (period from strobes)": lambda: average_all(clean),
        "average_sweeps × 4 transmitters (period from fitted clock)": lambda: average_all(
            clean, period_source="fit"
        ),
        "average_sweeps × 4 transmitters, 5 % corrupted events": lambda: average_all(dirty),
        "PostureCapture × 4: 100 chunks added, then gates() + result()": lambda: live(clean),
    }
    samples = {name: [] for name in variants}
    for _ in range(CALLS):
        for name, fn in variants.items():
            samples[name].append(timed_ms(fn))

    results = average_all(dirty)
    rejected = {k: sum(r.rejections[k] for r in results) for k in results[0].rejections}

    reference = next(iter(samples))
    ref_cpu = float(np.median([c for _, c in samples[reference]]))
    rows = []
    for name, values in samples.items():
        wall = np.array([w for w, _ in values])
        cpu = np.array([c for _, c in values])
        rows.append(
            {
                "variant": name,
                "cpu_median_ms": float(np.median(cpu)),
                "cpu_p95_ms": float(np.percentile(cpu, 95)),
                "wall_median_ms": float(np.median(wall)),
                "wall_p95_ms": float(np.percentile(wall, 95)),
                "cpu_ratio_to_first": float(np.median(cpu)) / ref_cpu,
                # The target is for averaging the 2 s; the live row also buffers 400 chunks.
                "cpu_fraction_of_target": (
                    float(np.median(cpu)) / TARGET_MS if name.startswith("average_sweeps") else None
                ),
            }
        )
    width = max(len(r["variant"]) for r in rows)
    print(
        f"Capture averaging: {len(clean)} events = {len(ids)} receivers × {TRANSMITTERS} "
        f"transmitters × {RATE_HZ:g} Hz × {SECONDS:g} s; {CALLS} calls each, interleaved"
    )
    print(
        f"{'variant':<{width}}  {'CPU ms':>6}  {'p95':>5}  {'wall ms':>7}  {'p95':>5}  "
        f"{'ratio':>5}  {'of 10 ms':>8}"
    )
    for r in rows:
        print(
            f"{r['variant']:<{width}}  {r['cpu_median_ms']:6.2f}  {r['cpu_p95_ms']:5.2f}  "
            f"{r['wall_median_ms']:7.2f}  {r['wall_p95_ms']:5.2f}  "
            f"{r['cpu_ratio_to_first']:5.2f}  "
            + (
                f"{100 * r['cpu_fraction_of_target']:7.0f}%"
                if r["cpu_fraction_of_target"] is not None
                else f"{'—':>8}"
            )
        )
    print(
        "ratio and 'of 10 ms' compare CPU medians (the wall time adds waiting for a core); the "
        "live row also buffers 400 chunks, so the averaging target does not apply to it."
    )
    print(f"rejections in the corrupted stream (4 transmitters): {rejected}")
    load = os.getloadavg()
    print(f"machine load average during the run: {load[0]:.1f} (1 min) on {os.cpu_count()} cores")

    out = pathlib.Path(__file__).parent / "results" / "capture.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(
        json.dumps(
            {
                "events": len(clean),
                "receivers": len(ids),
                "transmitters": TRANSMITTERS,
                "rate_hz": RATE_HZ,
                "seconds": SECONDS,
                "target_ms": TARGET_MS,
                "variants": rows,
                "rejections_corrupted": rejected,
                "machine": {
                    "python": platform.python_version(),
                    "processor": platform.machine(),
                    "cores": os.cpu_count(),
                    "load_average_1min": load[0],
                },
            },
            indent=2,
        )
    )


# ---------------------------------------------------------------------------- an hour, live
HOUR_S = 3600.0
BATCH_S = 0.01  # the link hands over what arrived in one read: one block every 10 ms
WINDOW_S = 60.0  # "start" and "end": the first and the last minute
GUI_POLL_S = 0.2  # between the windows, results are asked for as the GUI does, at 5 Hz
OLD_SAMPLES = 13  # points of the hour at which the whole-capture averaging is timed


def hour_stream(rng: np.random.Generator) -> np.ndarray:
    """An hour of 8 receivers × 4 transmitters × 50 Hz, in order of arrival (stamped with the
    host time at which its 10 ms block arrives), built in ten-minute pieces."""
    tx = seed000_transmitter()
    array = eight_receiver_array()
    _, poses = seed000_nest_postures()
    pieces = []
    piece_s = min(600.0, HOUR_S)
    for t in range(TRANSMITTERS):
        turn = rot_z(np.array(t * np.pi / 2 + 0.1))
        pose = Pose(turn @ poses[0].rotation, turn @ poses[0].translation)
        period = 1.0 / RATE_HZ * (1 + 0.01 * t)
        per_piece = round(piece_s / period)
        for k in range(round(HOUR_S / piece_s)):
            pieces.append(
                simulate_sweep_events(
                    tx,
                    pose.apply(array.positions),
                    rng,
                    revolutions=per_piece,
                    period_s=period,
                    tick_hz=TICK_HZ,
                    start_s=1.0 + 0.003 * t + k * per_piece * period,
                    first_revolution=k * per_piece,
                    transmitter_id=t,
                    dropout=0.01,
                    gross_error_rate=0.005,
                )
            )
    events = np.concatenate(pieces)
    events["host_time"] = np.ceil(events["t0_next"] / TICK_HZ / BATCH_S) * BATCH_S
    return events[np.argsort(events["host_time"], kind="stable")]


def whole_capture_ms(events: np.ndarray, ids) -> float:
    """CPU ms of what the live capture did before issue 21: average every event buffered so
    far, as one window (the averaging of a capture shorter than one block, exactly)."""
    import core.capture.averaging as averaging

    blocks = averaging.BLOCK_REVOLUTIONS
    averaging.BLOCK_REVOLUTIONS = 1 << 40  # one block: the single-window averaging
    try:
        return timed_ms(lambda: average_sweeps(events, TICK_HZ, ids, 0))[1]
    finally:
        averaging.BLOCK_REVOLUTIONS = blocks


def hour() -> None:
    rng = np.random.default_rng(7)
    ids = list(range(8))
    events = hour_stream(rng)
    edges = np.flatnonzero(np.diff(events["host_time"])) + 1
    starts = np.concatenate([[0], edges])
    ends = np.concatenate([edges, [len(events)]])
    batches = len(starts)
    times = events["host_time"][starts] - events["host_time"][0]
    print(
        f"Live capture of an hour: {len(events):,} events = {len(ids)} receivers × "
        f"{TRANSMITTERS} transmitters × {RATE_HZ:g} Hz × {HOUR_S:g} s, in {batches:,} batches "
        f"of {BATCH_S * 1e3:g} ms; one PostureCapture (transmitter 0)"
    )
    capture = PostureCapture(ids, TICK_HZ, 0, duration_s=2 * HOUR_S)
    start_costs, end_costs = [], []
    add_cpu = result_cpu = 0.0
    results = 0
    next_poll = 0.0
    for b in range(batches):
        chunk = events[starts[b] : ends[b]]
        in_window = times[b] < WINDOW_S or times[b] >= HOUR_S - WINDOW_S
        cpu = time.process_time_ns()
        capture.add(chunk)
        added = time.process_time_ns()
        add_cpu += added - cpu
        if in_window or times[b] >= next_poll:
            _ = capture.is_complete  # what feed_capture asks after a batch: a result
            done = time.process_time_ns()
            result_cpu += done - added
            results += 1
            next_poll = times[b] + GUI_POLL_S
            if in_window:
                (start_costs if times[b] < WINDOW_S else end_costs).append((done - cpu) / 1e6)
    final = capture.result()
    equal = _same_result(final, average_sweeps(capture.events_view(), TICK_HZ, ids, 0))
    per_result = result_cpu / results / 1e6
    new_total = (add_cpu / 1e6 + per_result * batches) / 1e3  # a result after every batch

    # The whole-capture averaging, timed at points of the same hour (an hour of it would
    # take days), its cost per batch interpolated between them for the total.
    sample_times = np.linspace(WINDOW_S / 2, HOUR_S, OLD_SAMPLES)
    old_costs = []
    for t in sample_times:
        upto = ends[np.searchsorted(times, t, side="right") - 1]
        old_costs.append(whole_capture_ms(events[:upto], ids))
    old_per_batch = np.interp(times, sample_times, old_costs)
    old_total = float(old_per_batch.sum()) / 1e3
    old_start = float(np.mean(old_per_batch[times < WINDOW_S]))
    old_end = float(np.mean(old_per_batch[times >= HOUR_S - WINDOW_S]))

    header = (
        f"{'averaging after every batch':<44} {'first minute':>13} {'last minute':>12} "
        f"{'CPU for the hour':>17} {'CPU / data time':>16}"
    )
    print(header)
    print("-" * len(header))
    rows = [
        ("whole capture each time (before)", old_start, old_end, old_total),
        (
            "incremental, by blocks (now)",
            float(np.median(start_costs)),
            float(np.median(end_costs)),
            new_total,
        ),
    ]
    for name, first, last, total in rows:
        print(
            f"{name:<44} {first:10.2f} ms {last:9.2f} ms {total:14.1f} s "
            f"{100 * total / HOUR_S:15.1f}%"
        )
    print(
        f"per batch: CPU of add() + the result that follows it (median over the minute's "
        f"{len(start_costs):,} / {len(end_costs):,} batches; before: the whole-capture "
        f"averaging timed at {OLD_SAMPLES} points of the hour and interpolated)."
    )
    print(
        f"now, measured: add() {add_cpu / 1e9:.1f} s for all batches, {results:,} results at "
        f"{per_result:.2f} ms each; the hour's total assumes a result after every batch."
    )
    print(f"final live result identical to average_sweeps over the same events: {equal}")
    print(
        "p95 per batch, now: "
        f"{np.percentile(start_costs, 95):.2f} ms (first minute), "
        f"{np.percentile(end_costs, 95):.2f} ms (last minute)"
    )
    load = os.getloadavg()
    print(f"machine load average during the run: {load[0]:.1f} (1 min) on {os.cpu_count()} cores")
    out = pathlib.Path(__file__).parent / "results" / "capture_hour.json"
    out.write_text(
        json.dumps(
            {
                "events": len(events),
                "batches": batches,
                "before": dict(
                    zip(("first_min_ms", "last_min_ms", "hour_cpu_s"), rows[0][1:], strict=True)
                ),
                "now": dict(
                    zip(("first_min_ms", "last_min_ms", "hour_cpu_s"), rows[1][1:], strict=True)
                ),
                "old_samples": {"t_s": sample_times.tolist(), "cpu_ms": old_costs},
                "final_identical": equal,
                "load_average_1min": load[0],
            },
            indent=2,
        )
    )


def _same_result(a, b) -> bool:
    import dataclasses

    for field in dataclasses.fields(a):
        x, y = getattr(a, field.name), getattr(b, field.name)
        if isinstance(x, np.ndarray):
            if not np.array_equal(x, y, equal_nan=x.dtype.kind == "f"):
                return False
        elif x != y and not (x != x and y != y):
            return False
    return True


if __name__ == "__main__":
    import sys

    hour() if sys.argv[1:] == ["hour"] else main()

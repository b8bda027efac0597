"""Receiver link benchmark: parser throughput and end-to-end latency at 4 × 8 × 50 Hz.

Run: ``.venv/bin/python bench/bench_hardware.py``. Prints two tables and writes
``bench/results/hardware.json``.

1. Parser throughput on a recorded stream of 4 transmitters × 8 receivers × 50 Hz, blocks
   as the front end sends them (one every 10 ms), read in chunks of different sizes, with
   and without garbage and damaged frames, against a decoder that makes one Python object
   per event. Variants are timed interleaved, repeat by repeat, so machine load affects them
   alike; the ratios are what carries over to other machines. Target: ≥ 200 000 events/s.
2. End-to-end latency, in real time, from the simulator handing a block to the pty to the
   averaged angles (``PostureCapture.result()``) that include it being available, through
   pyserial, the reader thread and the queue; the captures restart every 2 s like
   consecutive postures.
"""

from __future__ import annotations

import json
import pathlib
import platform
import statistics
import struct
import time

import numpy as np

from core.capture import PostureCapture
from core.capture.events import SWEEP_EVENT_DTYPE
from core.hardware import protocol as p
from core.hardware.parser import StreamParser
from core.hardware.transport import EventBatch, ReceiverLink
from core.scenes.seed000 import simulate_sweep_events
from core.simulator.device import SimulatedDevice, demo_scene

TRANSMITTERS, RECEIVERS, RATE_HZ = 4, 8, 50.0
STREAM_S = 30.0
REPEATS = 7
LATENCY_S = 12.0
POSTURE_S = 2.0


def recorded_stream(*, garbage=0.0, corrupt=0.0, seed=1) -> tuple[bytes, int]:
    """The bytes a front end sends for STREAM_S seconds of the scene, and the event count."""
    rng = np.random.default_rng(seed)
    scene = demo_scene(TRANSMITTERS, RECEIVERS, rate_hz=RATE_HZ, dropout=0.01)
    parts = []
    for spec in scene.transmitters:
        points = scene.receivers_in(spec, scene.world_from_array)
        parts.append(
            simulate_sweep_events(
                spec.model,
                points,
                rng,
                revolutions=round(STREAM_S / spec.period_s),
                period_s=spec.period_s,
                transmitter_id=spec.transmitter_id,
                dropout=scene.dropout,
            )
        )
    events = np.concatenate(parts)
    events = events[np.argsort(events["t0_next"], kind="stable")]  # order of completion
    block = np.floor(events["t0_next"] / (0.01 * 100e6)).astype(np.int64)
    edges = np.flatnonzero(np.diff(block)) + 1
    faults = np.random.default_rng(seed + 1)
    out, sequence = [], 0
    for chunk in np.split(events, edges):
        for start in range(0, len(chunk), p.MAX_RECORDS_PER_BLOCK):
            frame, sequence = p.encode_sweep_blocks(
                chunk[start : start + p.MAX_RECORDS_PER_BLOCK], sequence
            )
            if garbage and faults.random() < garbage:
                out.append(faults.bytes(int(faults.integers(1, 65))))
            if corrupt and faults.random() < corrupt:
                frame = bytearray(frame)
                frame[int(faults.integers(0, len(frame)))] ^= 0x04
                frame = bytes(frame)
            out.append(frame)
    return b"".join(out), len(events)


def parse_batched(data: bytes, chunk: int) -> int:
    parser = StreamParser()
    n = 0
    for k in range(0, len(data), chunk):
        n += len(parser.feed(data[k : k + chunk], 0.0).events)
    return n + len(parser.flush().events)


_RECORD = struct.Struct("<BBHIiiiiB")


def parse_per_event(data: bytes, chunk: int) -> int:
    """The same framing and checks, but one Python tuple per event, made an array at the
    end: what the batched decoder avoids."""
    buffer = bytearray()
    rows = []
    for k in range(0, len(data), chunk):
        buffer += data[k : k + chunk]
        pos = 0
        while True:
            i = buffer.find(p.SYNC, pos)
            if i < 0 or len(buffer) - i < p.HEADER_SIZE:
                pos = i if i >= 0 else len(buffer)
                break
            _, _, mtype, _, length = p.HEADER.unpack_from(buffer, i)
            check = int.from_bytes(buffer[i + 8 : i + 10], "little")
            if p.crc16(buffer[i : i + 8]) != check or length > p.MAX_PAYLOAD:
                pos = i + 1
                continue
            end = i + p.FRAME_OVERHEAD + length
            if end > len(buffer):
                pos = i
                break
            if p.crc32(buffer[i : end - 4]) != int.from_bytes(buffer[end - 4 : end], "little"):
                pos = i + 1
                continue
            if mtype == p.MessageType.SWEEP_BLOCK:
                base, size, count = p.BLOCK_HEADER.unpack_from(buffer, i + p.HEADER_SIZE)
                start = i + p.HEADER_SIZE + p.BLOCK_HEADER.size
                for tx, flags, rx, rev, t0, t1, t2, tn, q in _RECORD.iter_unpack(
                    bytes(buffer[start : start + count * size])
                ):
                    t0 += base
                    miss = p.WIRE_MISSING
                    rows.append(
                        (
                            tx,
                            rx,
                            rev,
                            t0,
                            t0 + t1 if t1 != miss else np.iinfo(np.int64).min,
                            t0 + t2 if t2 != miss else np.iinfo(np.int64).min,
                            t0 + tn if tn != miss else np.iinfo(np.int64).min,
                            q,
                            flags | (t1 == miss) | ((t2 == miss) << 1),
                            0.0,
                        )
                    )
            pos = end
        del buffer[:pos]
    return len(np.array(rows, dtype=SWEEP_EVENT_DTYPE))


def throughput() -> list[dict]:
    clean, n_clean = recorded_stream()
    dirty, n_dirty = recorded_stream(garbage=0.01, corrupt=0.01)
    variants = [
        ("batched, whole stream in one feed", parse_batched, clean, n_clean, len(clean)),
        ("batched, 4 KiB reads", parse_batched, clean, n_clean, 4096),
        ("batched, 512-byte reads", parse_batched, clean, n_clean, 512),
        ("batched, 64-byte reads (one USB FS packet)", parse_batched, clean, n_clean, 64),
        ("batched, 4 KiB reads, 1 % garbage + 1 % damaged", parse_batched, dirty, n_dirty, 4096),
        ("one Python tuple per event, 4 KiB reads", parse_per_event, clean, n_clean, 4096),
    ]
    times = {v[0]: [] for v in variants}
    counts = {}
    for _ in range(REPEATS):
        for name, fn, data, _, chunk in variants:
            t = time.perf_counter()
            counts[name] = fn(data, chunk)
            times[name].append(time.perf_counter() - t)
    rows = []
    for name, _, data, expected, chunk in variants:
        seconds = statistics.median(times[name])
        rows.append(
            {
                "variant": name,
                "events": counts[name],
                "expected_events": expected,
                "bytes": len(data),
                "chunk_bytes": chunk,
                "median_s": seconds,
                "events_per_s": counts[name] / seconds,
                "mb_per_s": len(data) / seconds / 1e6,
            }
        )
    return rows


def latency() -> dict:
    scene = demo_scene(TRANSMITTERS, RECEIVERS, rate_hz=RATE_HZ)
    with SimulatedDevice(scene, "pty", seed=3) as device:
        link = ReceiverLink(device.url).open()
        tick_hz = link.device_info.tick_hz
        ids = scene.receiver_ids
        link.start_streaming()
        offset = time.monotonic() - device.now_s()  # simulated → monotonic (speed 1)
        arrivals = []  # (keys of the batch, t queued → t received, t averaged)
        captures = {}
        posture_started = time.monotonic()
        process_start = time.process_time()
        wall_start = time.monotonic()
        while time.monotonic() - wall_start < LATENCY_S:
            item = link.get(timeout=0.5)
            if not isinstance(item, EventBatch):
                continue
            received = time.monotonic()
            if received - posture_started >= POSTURE_S:
                captures.clear()
                posture_started = received
            events = item.events
            for tx in np.unique(events["transmitter"]).tolist():
                capture = captures.get(tx)
                if capture is None:
                    capture = captures[tx] = PostureCapture(ids, tick_hz, tx, POSTURE_S)
                capture.add(events[events["transmitter"] == tx])
                capture.result()
            averaged = time.monotonic()
            arrivals.append((events[["transmitter", "receiver", "revolution"]], received, averaged))
        cpu = time.process_time() - process_start
        wall = time.monotonic() - wall_start
        link.stop_streaming()
        stats = link.statistics()
        link.close()
        sent = device.sent_events()
    handed = {
        (int(a), int(b), int(c)): t + offset
        for (a, b, c), t in zip(
            sent[["transmitter", "receiver", "revolution"]].tolist(),
            sent["host_time"].tolist(),
            strict=True,
        )
    }
    to_queue, to_angles = [], []
    for keys, received, averaged in arrivals[20:]:  # skip the start-up
        newest = max(handed[(int(a), int(b), int(c))] for a, b, c in keys.tolist())
        to_queue.append(received - newest)
        to_angles.append(averaged - newest)
    q = np.array(to_queue) * 1e3
    a = np.array(to_angles) * 1e3
    return {
        "batches": len(q),
        "events_per_s": stats.events / wall,
        "to_queue_ms": {
            "median": float(np.median(q)),
            "p95": float(np.percentile(q, 95)),
            "max": float(q.max()),
        },
        "to_angles_ms": {
            "median": float(np.median(a)),
            "p95": float(np.percentile(a, 95)),
            "max": float(a.max()),
        },
        "cpu_share": cpu / wall,
        "parse_errors": sum(stats.parse_errors.values()),
        "events_dropped": stats.events_dropped,
    }


def main() -> None:
    print(
        f"Receiver link benchmark — {TRANSMITTERS} transmitters × {RECEIVERS} receivers × "
        f"{RATE_HZ:g} Hz ({TRANSMITTERS * RECEIVERS * RATE_HZ:,.0f} events/s on the line)"
    )
    print(f"{platform.processor() or platform.machine()}, Python {platform.python_version()}")
    print()
    rows = throughput()
    reference = next(r for r in rows if r["variant"].startswith("one Python"))["events_per_s"]
    print(f"Parser throughput, {STREAM_S:g} s of stream, median of {REPEATS} interleaved runs")
    header = f"{'variant':50s} {'events/s':>12s} {'MB/s':>7s} {'× target':>9s} {'× per-event':>12s}"
    print(header)
    print("-" * len(header))
    for r in rows:
        print(
            f"{r['variant']:50s} {r['events_per_s']:12,.0f} {r['mb_per_s']:7.1f} "
            f"{r['events_per_s'] / 200_000:9.1f} {r['events_per_s'] / reference:12.1f}"
        )
    dirty = next(r for r in rows if "garbage" in r["variant"])
    print(
        f"(with faults {dirty['events']} of {dirty['expected_events']} events survive: the "
        "damaged blocks are rejected whole)"
    )
    print()
    lat = latency()
    print(
        f"End-to-end latency over a pty, real time, {LATENCY_S:g} s, {lat['batches']} batches "
        f"({lat['events_per_s']:,.0f} events/s received)"
    )
    label = "from the device handing a block to the pty, to"
    header = f"{label:50s} {'median':>8s} {'p95':>8s} {'max':>8s}"
    print(header)
    print("-" * len(header))
    for key, label in (
        ("to_queue_ms", "events in the link's queue (ms)"),
        ("to_angles_ms", "averaged angles including them (ms)"),
    ):
        v = lat[key]
        print(f"{label:50s} {v['median']:8.2f} {v['p95']:8.2f} {v['max']:8.2f}")
    print(
        f"CPU: simulator + link + 4 captures in one process use {100 * lat['cpu_share']:.0f} % "
        f"of one core; parse errors {lat['parse_errors']}, events dropped "
        f"{lat['events_dropped']}"
    )
    out = {"throughput": rows, "latency": lat}
    path = pathlib.Path(__file__).parent / "results" / "hardware.json"
    path.parent.mkdir(exist_ok=True)
    path.write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()

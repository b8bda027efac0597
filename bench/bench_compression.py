"""The optional compressors of a save's raw events, side by side with zlib in one run.

Run: ``.venv/bin/python bench/bench_compression.py``. Prints a table and writes
``bench/results/compression.json``.

10⁶ sweep events of the project benchmark's rig (4 transmitters × 8 receivers at 50 Hz),
shuffled and cut into the chunks a save writes (32768 rows), are deflated at level 1 — the
level saves use — by ISA-L and by zlib, and inflated back by zlib-ng and by zlib. Each
figure is the median of five passes on one thread, in seconds per 10⁶ events; the
ratios compare the two libraries measured side by side. This decides whether the optional
native wheels (``isal``, ``zlib-ng``) earn their place in the installer (issue 16).
"""

from __future__ import annotations

import json
import pathlib
import platform
import sys
import time
import zlib

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.bench_project import posture_events  # noqa: E402 (after the path is set)
from core.project.chunks import shuffle  # noqa: E402

EVENTS = 1_000_000
CHUNK_ROWS = 32768
PASSES = 5


def chunks_of(events: np.ndarray) -> list[bytes]:
    size = events.dtype.itemsize
    raw = events.tobytes()
    step = CHUNK_ROWS * size
    return [shuffle(raw[i : i + step], size) for i in range(0, len(raw), step)]


def median_time(work) -> float:
    times = []
    for _ in range(PASSES):
        t = time.perf_counter()
        work()
        times.append(time.perf_counter() - t)
    return float(np.median(times))


def main() -> None:
    rng = np.random.default_rng(0)
    template = posture_events(rng, 250, 0)
    events = np.concatenate([template] * (EVENTS // len(template) + 1))[:EVENTS]
    pieces = chunks_of(events)
    scale = 1e6 / EVENTS
    rows = []
    zlib_streams = [zlib.compress(p, 1) for p in pieces]
    zlib_deflate = median_time(lambda: [zlib.compress(p, 1) for p in pieces]) * scale
    rows.append(("deflate level 1", "zlib", zlib_deflate, sum(map(len, zlib_streams))))
    try:
        from isal import isal_zlib
    except ImportError:
        isal_zlib = None
    if isal_zlib is not None:
        streams = [isal_zlib.compress(p, 1) for p in pieces]
        t = median_time(lambda: [isal_zlib.compress(p, 1) for p in pieces]) * scale
        rows.append(("deflate level 1", "isal", t, sum(map(len, streams))))
    zlib_inflate = median_time(lambda: [zlib.decompress(s) for s in zlib_streams]) * scale
    rows.append(("inflate", "zlib", zlib_inflate, None))
    try:
        from zlib_ng import zlib_ng
    except ImportError:
        zlib_ng = None
    if zlib_ng is not None:
        t = median_time(lambda: [zlib_ng.decompress(s) for s in zlib_streams]) * scale
        rows.append(("inflate", "zlib-ng", t, None))

    print(f"Compression of a save's raw events: {EVENTS:,} events, {len(pieces)} chunks")
    print(f"{'step':<17}{'library':<10}{'s per 10⁶ events':>18}{'vs zlib':>9}{'bytes':>12}")
    results = []
    for step, library, seconds, size in rows:
        base = zlib_deflate if step.startswith("deflate") else zlib_inflate
        ratio = seconds / base
        print(
            f"{step:<17}{library:<10}{seconds:>18.3f}{ratio:>9.2f}"
            f"{size if size is not None else '':>12}"
        )
        results.append(
            {"step": step, "library": library, "s_per_1e6": seconds, "ratio": ratio, "bytes": size}
        )
    out = ROOT / "bench" / "results" / "compression.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps({"host": platform.node(), "rows": results}, indent=2))


if __name__ == "__main__":
    main()

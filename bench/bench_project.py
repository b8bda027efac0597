"""Project-file benchmark: save, load and review of projects with 10⁶ and 10⁷ raw events.

Run: ``.venv/bin/python bench/bench_project.py`` (``--quick`` for a smaller run). Prints a table
and writes ``bench/results/project.json``. Every measurement runs in a fresh subprocess, so
that peak memory (``ru_maxrss``) is the measurement's own; compression variants run in turn,
repeated, and the medians are reported.

Scenario: a day's work is 25 points × 5 postures; a posture is a 5 s capture of
4 transmitters × 8 receivers at 50 Hz (8000 sweep events), so 125 postures hold 10⁶ events;
each posture is averaged and resected from its own events (``core.project.solve``), so the
file holds what a real one does.
The review scenario has ten times as many postures (10⁷ events). The recording scenario
appends an hour of that rig (5.76 × 10⁶ events) to the spool in 50 ms chunks, as the GUI's
I/O thread does, then saves it as one project.

Targets (issue 8): save and load of 10⁶ events under 1 s each; opening the 10⁷-event project
for review under 1 s and 200 MB; recording an hour under 1 GB.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import platform
import resource
import subprocess
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

TRANSMITTERS, RECEIVERS, RATE_HZ, POSTURE_S = 4, 8, 50, 5.0
EVENTS_PER_POSTURE = int(TRANSMITTERS * RECEIVERS * RATE_HZ * POSTURE_S)  # 8000
VARIANTS = {
    "gzip-1 + shuffle (default)": {"compression": "gzip", "compression_level": 1},
    "gzip-4 + shuffle": {"compression": "gzip", "compression_level": 4},
    "gzip-6 + shuffle": {"compression": "gzip", "compression_level": 6},
    "lzf + shuffle": {"compression": "lzf"},
    "uncompressed": {"compression": None, "shuffle": False},
    # The default storage, but the save checks the records and event counts only, without
    # reading every new event back: what the read-back costs.
    "gzip-1, verify=structure": {"compression": "gzip", "compression_level": 1},
}
VERIFY = {"gzip-1, verify=structure": "structure"}


def peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


# ---------------------------------------------------------------------------- building
def bench_array():
    """The seed-000 array (000 Table 2) with two more receivers: 8, as the scenario says."""
    import numpy as np

    from core.instruments.array import ReceiverArray
    from core.scenes.seed000 import SEED000_ARRAY

    positions = np.vstack(
        [np.array(list(SEED000_ARRAY.values())), [[150, 200, -600], [-250, 120, -300]]]
    )
    return ReceiverArray(positions, (*SEED000_ARRAY, "P6", "P7"), position_sigma=0.02)


def posture_events(rng, revolutions: int, first_revolution: int, pose_index: int = 0):
    """One posture's events: 4 transmitters (channels 0–3, own phases and periods) × the
    8 receivers (IDs 0–7) of the array in one Table 3 pose."""
    import numpy as np

    from core.scenes.seed000 import (
        seed000_nest_postures,
        seed000_transmitter,
        simulate_sweep_events,
    )

    tx = seed000_transmitter()
    _, poses = seed000_nest_postures()
    points = poses[pose_index % len(poses)].apply(bench_array().positions)
    blocks = [
        simulate_sweep_events(
            tx,
            points,
            rng,
            revolutions=revolutions,
            transmitter_id=k,
            start_s=1.0 + 0.0037 * k,
            period_s=0.02 * (1 + 1e-4 * k),
            first_revolution=first_revolution,
        )
        for k in range(TRANSMITTERS)
    ]
    events = np.concatenate(blocks)
    return events[np.argsort(events["host_time"], kind="stable")]


def build(path: pathlib.Path, postures: int, spool_path: pathlib.Path) -> dict:
    """A project of ``postures`` postures recorded through a spool, each averaged and
    resected from its own raw events as the program does it, saved to ``path``."""
    import numpy as np

    from core.capture.events import EventBlock
    from core.project import model, records, store
    from core.project.solve import solve_posture
    from core.project.spool import EventSpool
    from core.scenes.seed000 import seed000_transmitter

    rng = np.random.default_rng(1)
    spool = EventSpool.create(spool_path)
    project = model.Project.new(records.Metadata("Benchmark", "Hall 3", "bench"), spool=spool)
    tx_record = project.add_transmitter(seed000_transmitter(), "entered")
    array_record = project.add_array(bench_array())
    settings = records.SolveSettings()
    revolutions = int(RATE_HZ * POSTURE_S)
    templates = [posture_events(rng, revolutions, 0, j) for j in range(5)]
    for k in range(postures // 5):
        point = project.add_point(f"P{k + 1:04d}")
        for j in range(5):
            events = templates[j].copy()
            events["revolution"] += (k * 5 + j) * revolutions  # every block its own capture
            events["t0"] += rng.integers(-3, 4, len(events))
            block = EventBlock(events, 100e6, "bench")
            solved = solve_posture(block, tx_record, array_record, settings)
            project.add_posture(
                point.id,
                transmitter_id=tx_record.id,
                array_id=array_record.id,
                events=block,
                settings=settings,
                averaged=solved.averaged,
                resection=solved.resection,
            )
    document = store.create_project(path, project)
    document.close()
    spool.close()
    return {"events": project.state.event_count, "postures": postures}


# ---------------------------------------------------------------------------- measurements
def measure_save_load(workdir: pathlib.Path, variant: str, postures: int) -> dict:
    """First save from the spool, open for editing, read all events, re-save."""
    from core.capture.events import SWEEP_EVENT_DTYPE, EventBlock
    from core.project import model, store
    from core.project.codecs import WriteOptions
    from core.project.spool import EventSpool

    options = WriteOptions(**VARIANTS[variant])
    source = workdir / "source.fieldcal"
    state = store.read_project_file(source).state
    # The same content, spooled afresh, as a session that just recorded it.
    spool = EventSpool.create(workdir / f"v{abs(hash(variant))}.spool")
    project = model.Project.new(state.metadata, spool=spool)
    tx_id = project.add_transmitter(
        next(iter(state.transmitters.values())).transmitter, "entered"
    ).id
    array_id = project.add_array(next(iter(state.arrays.values())).array).id
    for point in state.points.values():
        new = project.add_point(point.name)
        for p in point.postures:
            block = p.events.load()
            project.add_posture(
                new.id,
                transmitter_id=tx_id,
                array_id=array_id,
                events=EventBlock(block.events, block.tick_hz, block.source),
                settings=p.settings,
                averaged=p.averaged,
                resection=p.resection,
            )
    target = workdir / f"v{abs(hash(variant))}.fieldcal"
    target.unlink(missing_ok=True)
    verify = VERIFY.get(variant, "new")
    t = time.perf_counter()
    document = store.create_project(target, project, options=options, verify=verify)
    save_s = time.perf_counter() - t
    document.close()
    spool.close()
    size = target.stat().st_size
    events = project.state.event_count

    t = time.perf_counter()
    opened = store.open_project(target)
    open_s = time.perf_counter() - t
    t = time.perf_counter()
    count = sum(len(r.load()) for r in opened.project.state.raw_event_blocks().values())
    events_s = time.perf_counter() - t
    assert count == events
    opened.project.set_metadata(notes="re-saved")
    t = time.perf_counter()
    opened.save(options=options, verify=verify)
    resave_s = time.perf_counter() - t
    opened.close()
    return {
        "variant": variant,
        "events": events,
        "postures": postures,
        "save_s": save_s,
        "open_s": open_s,
        "read_events_s": events_s,
        "load_s": open_s + events_s,
        "resave_s": resave_s,
        "bytes": size,
        "bytes_per_event": size / events,
        "raw_bytes_per_event": SWEEP_EVENT_DTYPE.itemsize,
        "peak_mb": peak_mb(),
    }


def measure_review(path: pathlib.Path) -> dict:
    from core.project.review import ProjectReview

    baseline = peak_mb()
    t = time.perf_counter()
    review = ProjectReview.open(path)
    summary = review.summary
    listed = (len(summary.postures), summary.event_count, len(summary.points))
    summary_s = time.perf_counter() - t
    first = summary.postures[len(summary.postures) // 2].posture_id
    t = time.perf_counter()
    review.posture(first)
    posture_s = time.perf_counter() - t
    t = time.perf_counter()
    block = review.events(first)
    events_s = time.perf_counter() - t
    return {
        "postures": listed[0],
        "events": listed[1],
        "points": listed[2],
        "summary_s": summary_s,
        "one_posture_s": posture_s,
        "one_posture_events_s": events_s,
        "one_posture_event_count": len(block),
        "peak_mb": peak_mb(),
        "peak_mb_after_imports": baseline,
        "file_bytes": path.stat().st_size,
    }


def measure_recording(workdir: pathlib.Path, seconds: float) -> dict:
    """An hour of the full rig into the spool in 50 ms chunks, then saved."""
    import numpy as np

    from core.project import model, records, store
    from core.project.rawevents import RawEvents
    from core.project.spool import EventSpool

    rng = np.random.default_rng(3)
    chunk_s = 0.05
    revolutions = 250
    template = posture_events(rng, revolutions, 0)  # 5 s of the rig
    per_chunk = int(TRANSMITTERS * RECEIVERS * RATE_HZ * chunk_s)
    spool = EventSpool.create(workdir / "hour.spool")
    from core.scenes.seed000 import seed000_transmitter

    project = model.Project.new(records.Metadata("Hour"), spool=spool)
    tx_id = project.add_transmitter(seed000_transmitter(), "entered").id
    array_id = project.add_array(bench_array()).id
    point = project.add_point("long capture")
    writer = spool.begin(100e6, "bench")
    t = time.perf_counter()
    chunks = int(seconds / chunk_s)
    for i in range(chunks):
        start = (i * per_chunk) % len(template)
        piece = template[start : start + per_chunk].copy()
        piece["revolution"] += (i * per_chunk // len(template)) * revolutions
        writer.append(piece)
        if i % 20 == 0:  # the I/O thread syncs about once a second
            spool.sync()
    raw = RawEvents.from_spool(spool.path, writer.finish())
    record_s = time.perf_counter() - t
    record_peak = peak_mb()
    posture = project.new_posture(transmitter_id=tx_id, array_id=array_id, events=raw)
    project.add_posture(point.id, posture)
    t = time.perf_counter()
    document = store.create_project(workdir / "hour.fieldcal", project)
    save_s = time.perf_counter() - t
    document.close()
    spool.close()
    return {
        "events": raw.count,
        "chunks": chunks,
        "record_s": record_s,
        "save_s": save_s,
        "peak_mb_recording": record_peak,
        "peak_mb_after_save": peak_mb(),
        "file_bytes": (workdir / "hour.fieldcal").stat().st_size,
    }


# ---------------------------------------------------------------------------- driver
def child(args) -> None:
    workdir = pathlib.Path(args.workdir)
    if args.task == "build":
        out = build(workdir / args.name, args.postures, workdir / f"{args.name}.spool")
    elif args.task == "save_load":
        out = measure_save_load(workdir, args.variant, args.postures)
    elif args.task == "review":
        out = measure_review(workdir / args.name)
    else:
        out = measure_recording(workdir, args.seconds)
    print(json.dumps(out))


def run(task: str, workdir: pathlib.Path, **kw) -> dict:
    cmd = [sys.executable, __file__, "--child", task, "--workdir", str(workdir)]
    for key, value in kw.items():
        cmd += [f"--{key}", str(value)]
    out = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    if out.returncode != 0:
        raise RuntimeError(out.stderr)
    return json.loads(out.stdout.strip().splitlines()[-1])


def median(values):
    values = sorted(values)
    return values[len(values) // 2]


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--child")
    parser.add_argument("--workdir")
    parser.add_argument("--name", default="")
    parser.add_argument("--variant", default="")
    parser.add_argument("--postures", type=int, default=125)
    parser.add_argument("--seconds", type=float, default=3600.0)
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    if args.child:
        args.task = args.child
        child(args)
        return

    repeats = 1 if args.quick else 3
    big_postures = 250 if args.quick else 1250
    hour_s = 600.0 if args.quick else 3600.0
    results = {"machine": f"{platform.machine()}, Python {platform.python_version()}"}
    with tempfile.TemporaryDirectory(prefix="fieldcal-bench-") as tmp:
        workdir = pathlib.Path(tmp)
        run("build", workdir, name="source.fieldcal", postures=125)
        rows = {v: [] for v in VARIANTS}
        for _ in range(repeats):
            for variant in VARIANTS:  # interleaved, so machine load affects all alike
                rows[variant].append(run("save_load", workdir, variant=variant, postures=125))
        save_load = {}
        for variant, runs in rows.items():
            save_load[variant] = {
                k: median([r[k] for r in runs]) for k in runs[0] if k != "variant"
            }
        results["save_load_1e6"] = save_load
        build_info = run("build", workdir, name="big.fieldcal", postures=big_postures)
        reviews = [run("review", workdir, name="big.fieldcal") for _ in range(repeats)]
        results["review_1e7"] = {k: median([r[k] for r in reviews]) for k in reviews[0]}
        results["review_1e7"]["build"] = build_info
        results["recording"] = run("recording", workdir, seconds=hour_s)

    print("Project-file benchmark —", results["machine"])
    print()
    default = next(iter(VARIANTS))
    events = save_load[default]["events"]
    print(f"Save and load, {events:,} raw events in 125 postures (medians of {repeats}):")
    header = f"{'variant':28s} {'save s':>7s} {'open s':>7s} {'+events s':>9s} {'load s':>7s}"
    header += f" {'re-save s':>9s} {'B/event':>8s} {'vs default':>10s}"
    print(header)
    base = save_load[default]
    for variant, r in save_load.items():
        print(
            f"{variant:28s} {r['save_s']:7.2f} {r['open_s']:7.2f} {r['read_events_s']:9.2f}"
            f" {r['load_s']:7.2f} {r['resave_s']:9.2f} {r['bytes_per_event']:8.2f}"
            f" {r['save_s'] / base['save_s']:9.2f}×"
        )
    print(f"(raw record: {base['raw_bytes_per_event']} B/event; targets: save < 1 s, load < 1 s)")
    print()
    rv = results["review_1e7"]
    size_mb = rv["file_bytes"] / 1e6
    print(f"Review of {rv['events']:,} events in {rv['postures']:,} postures ({size_mb:.0f} MB):")
    print(f"  open + summary              {rv['summary_s']:7.3f} s   (target < 1 s)")
    print(f"  one posture on demand       {rv['one_posture_s']:7.3f} s")
    n = rv["one_posture_event_count"]
    print(f"  its {n} events on demand     {rv['one_posture_events_s']:7.3f} s")
    python_mb = rv["peak_mb_after_imports"]
    print(f"  peak memory                 {rv['peak_mb']:7.0f} MB  (target < 200 MB;")
    print(f"                              {python_mb:7.0f} MB of it Python, numpy, scipy, h5py)")
    print()
    rec = results["recording"]
    print(f"Recording {rec['events']:,} events ({rec['chunks']:,} chunks of 50 ms) into the spool:")
    print(f"  recording                   {rec['record_s']:7.1f} s")
    print(f"  peak memory while recording {rec['peak_mb_recording']:7.0f} MB  (target < 1 GB)")
    per_event = rec["file_bytes"] / rec["events"]
    print(f"  saving it as a project      {rec['save_s']:7.1f} s  ({per_event:.2f} B/event)")
    print(f"  peak memory after saving    {rec['peak_mb_after_save']:7.0f} MB")

    path = ROOT / "bench" / "results" / "project.json"
    path.parent.mkdir(exist_ok=True)
    path.write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()

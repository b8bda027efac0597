"""Report benchmark: the report and exports of a project with 200 points and 10⁶ raw events.

Run: ``.venv/bin/python bench/bench_report.py`` (``--points 20`` for a quick run). Builds the
project the way the program does — seed-000 transmitter and array, 3 postures per point
simulated as raw sweep events (10 ns jitter), each averaged and resected, the points
combined, docked to 12 total-station points (8 docking, 4 check, 0.5 mm noise) and
accepted — saves it, then measures in a fresh subprocess (so that peak memory is the
report's own): opening it read-only and building the report; the PDF; the HTML; the
CSV, JSON, PROJ, GSI and LandXML exports. Times are the median of ``--repeat`` runs; peak
memory is tracemalloc's peak of Python allocations during one full run, and the process's
maximum resident set. Target (issue 19): the whole report under 3 s, memory bounded.
"""

from __future__ import annotations

import argparse
import itertools
import json
import pathlib
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
import tracemalloc

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def build(path: pathlib.Path, points: int, events: int, seed: int = 19) -> int:
    """Save the benchmark project at ``path``; returns its raw-event count."""
    import numpy as np

    from core.capture.events import EventBlock
    from core.docking.control_points import ControlPointSet
    from core.project import model, records, store
    from core.project.solve import solve_point, solve_posture
    from core.scenes.seed000 import (
        posture_on_point,
        seed000_array,
        seed000_site_from_tx,
        seed000_transmitter,
        simulate_sweep_events,
    )

    rng = np.random.default_rng(seed)
    tx = seed000_transmitter()
    array = seed000_array(position_sigma=0.02)
    project = model.Project.new(
        records.Metadata(
            "Bench hall",
            "Shipyard, dock 4",
            "Benchmark",
            (records.Instrument("transmitter", "RL-200", "TX-0042"),),
        )
    )
    tx_record = project.add_transmitter(tx, "factory file", serial="TX-0042")
    array_record = project.add_array(array, serial="ARR-7")
    postures = 3
    # One event per receiver and revolution (both fans of a sweep in one event).
    revolutions = max(5, round(events / (points * postures * len(array))))
    settings = records.SolveSettings()
    distance = rng.uniform(5000, 14000, points)
    azimuth = rng.uniform(-0.6, 0.6, points) + np.arctan2(1474.0, 9558.6)
    height = rng.uniform(-1500, 800, points)
    truth = np.column_stack([distance * np.cos(azimuth), distance * np.sin(azimuth), height])
    names = [f"P{k + 1:03d}" for k in range(points)]
    total = 0
    for name, point_tx in zip(names, truth, strict=True):
        point = project.add_point(name)
        for j in range(postures):
            pose = posture_on_point(point_tx, j)
            raw = simulate_sweep_events(
                tx,
                pose.apply(array.positions),
                rng,
                revolutions=revolutions,
                receiver_ids=array_record.receiver_ids,
            )
            total += len(raw)
            block = EventBlock(raw, 100e6, "simulator")
            solved = solve_posture(block, tx_record, array_record, settings)
            project.add_posture(
                point.id,
                project.new_posture(
                    transmitter_id=tx_record.id,
                    array_id=array_record.id,
                    events=block,
                    settings=settings,
                    averaged=solved.averaged,
                    resection=solved.resection,
                    label=f"posture {j + 1}",
                ),
            )
        project.set_point_estimate(point.id, solve_point(project.state, point.id))
    state = project.state
    estimates = [state.points[p.id].estimate for p in state.points.values()]
    source = ControlPointSet(
        tuple(names),
        np.array([e.point for e in estimates]),
        frame="tx",
        covariance=np.array([e.covariance for e in estimates]),
    )
    control_ids = names[:: max(1, points // 12)][:12]
    rows = [names.index(i) for i in control_ids]
    site = seed000_site_from_tx().apply(truth[rows]) + rng.normal(scale=0.5, size=(len(rows), 3))
    cps = project.add_control_points(
        ControlPointSet(
            tuple(control_ids),
            site,
            covariance=np.broadcast_to(np.eye(3) * 0.25, (len(rows), 3, 3)),
        ),
        source_file="total_station.csv",
    )
    use = {i: ("check" if k >= 8 else "docking") for k, i in enumerate(control_ids)}
    docking = project.add_docking(cps.id, source, use=use)
    project.replace_record(
        "dockings", records.DockingRecord(**{**docking.__dict__, "label": "accepted"}), "accept"
    )
    store.create_project(path, project).close()
    return total


def measure(path: pathlib.Path, out: pathlib.Path, repeat: int) -> dict:
    from core.project.review import ProjectReview
    from core.report import build_report, export_text
    from core.report.html import render_html
    from core.report.pdf import render_pdf

    stages = ("open + build report", "PDF", "HTML", "exports (5)", "total")
    wall: dict[str, list[float]] = {k: [] for k in stages}
    cpu: dict[str, list[float]] = {k: [] for k in stages}
    for _ in range(repeat):
        marks = [(time.perf_counter(), time.process_time())]
        report = build_report(ProjectReview.open(path))
        marks.append((time.perf_counter(), time.process_time()))
        pdf = render_pdf(report)
        marks.append((time.perf_counter(), time.process_time()))
        html = render_html(report)
        marks.append((time.perf_counter(), time.process_time()))
        for kind in ("csv", "json", "proj", "gsi", "landxml"):
            export_text(kind, report)
        marks.append((time.perf_counter(), time.process_time()))
        spans = [(b[0] - a[0], b[1] - a[1]) for a, b in itertools.pairwise(marks)]
        spans.append((marks[-1][0] - marks[0][0], marks[-1][1] - marks[0][1]))
        for key, (w, c) in zip(stages, spans, strict=True):
            wall[key].append(w)
            cpu[key].append(c)
    tracemalloc.start()
    report = build_report(ProjectReview.open(path))
    render_pdf(report)
    render_html(report)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return {
        "seconds": {k: statistics.median(v) for k, v in wall.items()},
        "cpu_seconds": {k: statistics.median(v) for k, v in cpu.items()},
        "load_average": list(__import__("os").getloadavg()),
        "pdf_pages": pdf.count(b"/Type /Page\n") or pdf.count(b"/Type /Page"),
        "pdf_bytes": len(pdf),
        "html_bytes": len(html.encode()),
        "tracemalloc_peak_mb": peak / 1e6,
        "max_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "points": len(report.points),
        "warnings": len(report.warnings),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=200)
    parser.add_argument("--events", type=int, default=1_000_000)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--measure", type=pathlib.Path, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.measure:
        print(json.dumps(measure(args.measure, args.measure, args.repeat)))
        return 0
    with tempfile.TemporaryDirectory() as folder:
        path = pathlib.Path(folder) / "bench.fieldcal"
        t0 = time.perf_counter()
        events = build(path, args.points, args.events)
        built = time.perf_counter() - t0
        run = subprocess.run(
            [sys.executable, __file__, "--measure", str(path), "--repeat", str(args.repeat)],
            capture_output=True,
            text=True,
            check=True,
            cwd=ROOT,
        )
        result = json.loads(run.stdout.strip().splitlines()[-1])
        size = path.stat().st_size
    print(f"Report benchmark — {platform.python_version()}, {platform.machine()}")
    print(
        f"project: {args.points} points × 3 postures, {events:,} raw events, "
        f"{size / 1e6:.1f} MB file (built and saved in {built:.0f} s)"
    )
    print(f"{'stage':<24}{'wall s':>10}{'CPU s':>10}   (medians of {args.repeat})")
    for key, value in result["seconds"].items():
        print(f"{key:<24}{value:>10.3f}{result['cpu_seconds'][key]:>10.3f}")
    print(
        f"PDF: {result['pdf_pages']} pages, {result['pdf_bytes'] / 1e6:.2f} MB; "
        f"HTML {result['html_bytes'] / 1e6:.2f} MB; {result['warnings']} warnings"
    )
    print(
        f"peak memory: tracemalloc {result['tracemalloc_peak_mb']:.0f} MB (Python allocations), "
        f"max RSS {result['max_rss_mb']:.0f} MB (whole process)"
    )
    load = ", ".join(f"{v:.1f}" for v in result["load_average"])
    print(f"host load average during the run: {load} (on {__import__('os').cpu_count()} cores)")
    met = result["seconds"]["total"] < 3
    print(f"target: total < 3 s wall → {'met' if met else 'NOT met'} on this host")
    results = ROOT / "bench" / "results"
    results.mkdir(exist_ok=True)
    (results / "report.json").write_text(
        json.dumps({"points": args.points, "events": events, **result}, indent=2) + "\n"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())

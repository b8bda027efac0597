"""The ``fieldcal`` command.

``fieldcal demo`` runs the headless demonstration the real way: sweep events with timing
jitter for four postures of the seed-000 receiver array on one nest point about 9.7 m from
the seed-000 transmitter → posture capture (averaging, rejection, quality gates) →
resection → posture set, printed as the self-verification table of 000 Table 4, with the
posture advisor's verdict.

Nothing here imports Qt at module level, so the headless commands work without a display.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from core.errors import FieldCalError


def _number(low: float, *, inclusive: bool, high: float | None = None):
    """An argparse type: a float not below ``low`` (or above ``low`` when not inclusive)."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        ok = np.isfinite(value) and (value >= low if inclusive else value > low)
        if high is not None:
            ok = ok and value < high
        if not ok:
            bound = f"{'at least' if inclusive else 'greater than'} {low:g}"
            raise argparse.ArgumentTypeError(
                f"{text} must be {bound}" + (f" and below {high:g}" if high is not None else "")
            )
        return value

    return parse


def _demo(args: argparse.Namespace) -> int:
    from core.instruments.array import ReceiverArray
    from core.scenes import seed000 as simulate
    from core.station.advisor import advise_postures
    from core.station.postures import combine_postures
    from core.station.resection import resect

    rng = np.random.default_rng(args.seed)
    tx = simulate.seed000_transmitter()
    array = simulate.seed000_array(position_sigma=args.geometry_mm)
    nest, poses = simulate.seed000_nest_postures()
    revolutions = max(2, round(args.seconds * args.rate))
    # The real array differs from its calibration by one error, the same in every posture.
    true_array = ReceiverArray(
        array.positions + rng.normal(scale=args.geometry_mm, size=array.positions.shape),
        array.names,
    )
    print("FieldCal demo — the seed-000 posture test from simulated sweep events")
    print(f"  transmitter: 000 Table 1;  array: 000 Table 2 ({len(array)} receivers)")
    print(
        f"  simulated: {args.seconds:g} s per posture at {args.rate:g} Hz ({revolutions} "
        f"revolutions), timing jitter {args.jitter_ns:g} ns, {100 * args.dropout:g} % missed "
        f"fans, {100 * args.reflections:g} % reflections, array calibration error "
        f"{args.geometry_mm:g} mm"
    )
    print(
        f"  true nest point (mm): X {nest[0]:.1f}  Y {nest[1]:.1f}  Z {nest[2]:.1f} "
        f"({np.linalg.norm(nest) / 1000:.2f} m from the transmitter)"
    )
    print()
    print(f"{'Posture':<8}{'used':>6}{'rejected':>9}  gates")
    results, errors = [], []
    for k, pose in enumerate(poses, start=1):
        averaged, gates = _demo_capture(
            args, tx, pose.apply(true_array.positions), array.names, k, rng
        )
        failed = [g for g in gates if not g.passed]
        verdict = "all passed" if not failed else "; ".join(g.message for g in failed)
        print(f"{k:<8}{int(averaged.used.sum()):>6}{int(averaged.rejected.sum()):>9}  {verdict}")
        try:
            results.append(resect(tx, array, averaged.angles, sigma=averaged.standard_errors))
        except FieldCalError as error:
            errors.append(f"posture {k}: {error}")
    for line in errors:
        print(f"  not solved — {line}")
    if not results:
        print("No posture could be solved.")
        return 1
    print()
    labels = [str(k) for k in range(1, len(results) + 1)]
    posture_set = combine_postures(results, tx=tx, array=array, true_point=nest, labels=labels)
    print(posture_set.verification_table().as_text())
    print(
        f"σ: each posture's standard deviations from the capture's timing noise and the array's "
        f"{args.geometry_mm:g} mm calibration error, which all postures share."
    )
    print("The paper's measured Table 4 has ΔL of 2.6, 1.8, 0.4 and 1.0 mm (average 1.5 mm).")
    print()
    advice = advise_postures(tx, array, results)
    print("Posture advisor: " + advice.summary())
    timing, arr = np.trace(advice.timing_part), np.trace(advice.array_part)
    print(
        f"  of that, timing noise {np.sqrt(timing):.2f} mm and the array calibration "
        f"{np.sqrt(arr):.2f} mm (root trace)."
    )
    return 0


def _demo_capture(args: argparse.Namespace, tx, receivers_tx: np.ndarray, names, k: int, rng):
    """Posture ``k`` of the headless demo: its simulated sweep events read in 0.1 s pieces
    by a live capture, as the GUI reads them. Returns (averaged angles, live gates)."""
    from core.capture import PostureCapture
    from core.scenes import seed000 as simulate

    tick_hz = 100e6
    events = simulate.simulate_sweep_events(
        tx,
        receivers_tx,
        rng,
        revolutions=max(2, round(args.seconds * args.rate)),
        period_s=1.0 / args.rate,
        tick_hz=tick_hz,
        start_s=1.0 + 20.0 * k,
        first_revolution=round(20.0 * k * args.rate),
        timing_jitter_s=args.jitter_ns * 1e-9,
        dropout=args.dropout,
        gross_error_rate=args.reflections,
    )
    capture = PostureCapture(
        range(len(receivers_tx)), tick_hz, duration_s=args.seconds, names=names
    )
    for chunk in np.array_split(events, max(1, round(args.seconds * 10))):
        capture.add(chunk)
    return capture.result(), capture.gates()


def _simulate_device(args: argparse.Namespace) -> int:
    import signal
    import threading
    import time

    from core.simulator.device import SimulatedDevice, demo_scene

    scene = demo_scene(
        args.transmitters,
        args.receivers,
        posture=args.posture,
        rate_hz=args.rate,
        timing_jitter_s=args.jitter_ns * 1e-9,
        dropout=args.dropout,
        gross_error_rate=args.gross_errors,
    )
    device = SimulatedDevice(
        scene,
        "tcp" if args.tcp is not None else "pty",
        tcp_port=args.tcp or 0,
        seed=args.seed,
        tick_hz=args.tick_hz,
        speed=args.speed,
        garbage_rate=args.garbage,
        corrupt_rate=args.corrupt,
        keep_log=False,
    )
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    failed = False
    with device:
        print(
            f"FieldCal simulated receiver: {args.transmitters} transmitter(s) × "
            f"{args.receivers} receivers, heads at {args.rate:g} Hz, posture {args.posture} "
            f"of 000 Table 3, seed {args.seed}"
        )
        print(f"  port: {device.url}")
        print("  open it in FieldCal, or from Python:")
        print(f"    ReceiverLink({device.url!r}).open()")
        print("  Ctrl-C stops the device.", flush=True)
        started = time.monotonic()
        end = started + args.duration if args.duration else float("inf")
        next_report = started + args.report_every
        try:
            # Wake at least every 0.2 s: the deadline, SIGTERM and a failed device loop are
            # noticed at once, whatever the report interval.
            while not stop.wait(max(0.0, min(0.2, next_report - time.monotonic()))):
                now = time.monotonic()
                if not device.running:
                    print(f"fieldcal: the simulator stopped: {device.failure!r}", file=sys.stderr)
                    failed = True
                    break
                if now >= end:
                    break
                if now >= next_report:
                    next_report += args.report_every * max(
                        1, (now - next_report) // args.report_every + 1
                    )
                    s = device.statistics()
                    print(
                        f"  {now - started:7.1f} s  host "
                        f"{'attached' if s.host_attached else 'not attached'}, "
                        f"{s.commands} commands, {s.events_sent} events sent, "
                        f"{s.events_dropped} dropped",
                        flush=True,
                    )
        except KeyboardInterrupt:
            pass
    print("  device stopped.", flush=True)
    return 1 if failed else 0


_REPORT_OUTPUTS = (
    ("output", "pdf", "the PDF report"),
    ("html", "html", "the same report as one HTML file"),
    ("csv", "csv", "points in the site and transmitter frames with σ and 95 % radius"),
    ("json", "json", "the transform with its covariance (docs/report-formats.md)"),
    ("proj", "proj", "the transform as a PROJ pipeline string"),
    ("gsi", "gsi", "site coordinates as Leica GSI-16 for stake-out"),
    ("landxml", "landxml", "site coordinates as LandXML 1.2 CgPoints"),
)


def _report(args: argparse.Namespace) -> int:
    from core.project.review import ProjectReview
    from core.report import build_report, write_export

    wanted = [(kind, getattr(args, dest)) for dest, kind, _ in _REPORT_OUTPUTS]
    wanted = [(kind, path) for kind, path in wanted if path]
    if not wanted:
        print(
            "fieldcal report: nothing to write; give -o REPORT.pdf and/or --html, --csv, "
            "--json, --proj, --gsi, --landxml with a file name each.",
            file=sys.stderr,
        )
        return 2
    review = ProjectReview.open(args.project)
    report = build_report(review, reproduce=args.reproduce)
    if not report.accepted:
        print(
            f"fieldcal report: {review.path.name} has no accepted docking, so there is no "
            "certified site frame to report. Open the project, accept a docking on the "
            "Docking page, save, and run the report again.",
            file=sys.stderr,
        )
        return 3
    for kind, path in wanted:
        written = write_export(kind, report, path)
        print(f"{kind:>8}: {written}")
    verdict = report.verdict
    failing = sum(w.severity == "fail" for w in report.warnings)
    print(
        f"{review.path.name}: {verdict.headline}; check points {verdict.check_verdict}; "
        f"{len(report.warnings)} warning(s), {failing} failing."
    )
    return 0


def _gui(args: argparse.Namespace, demo: bool = False) -> int:
    from app.gui import run

    return run(demo=demo, project=getattr(args, "project", None))


class _VersionAction(argparse.Action):
    """``--version``: the version is read only when asked (it imports the project package)."""

    def __init__(self, option_strings, dest=argparse.SUPPRESS, **kwargs):
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, **kwargs)

    def __call__(self, parser, namespace, values, option_string=None):
        from core.project.schema import program_version

        print(f"fieldcal {program_version()}")
        parser.exit()


def _self_test(args: argparse.Namespace) -> int:
    from app.self_test import run

    return run()


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="fieldcal",
        description="Field calibration of rotary-laser (wMPS / iGPS) transmitters.",
    )
    parser.add_argument("--version", action=_VersionAction, help="print the version and exit")
    parser.add_argument(
        "--self-test",
        action="store_true",
        help="check this installation: open the window offscreen, calibrate, dock, save and "
        "re-read a project with the built-in simulator, print each check; exit 0 if all pass",
    )
    sub = parser.add_subparsers(dest="command")
    _add_gui(sub)
    _add_demo(sub)
    _add_simulate_device(sub)
    _add_report(sub)
    return parser


def _add_gui(sub) -> None:
    gui = sub.add_parser("gui", help="open the desktop application (the default)")
    gui.add_argument(
        "project",
        nargs="?",
        help="a .fieldcal project to open (what the desktop's file association passes)",
    )
    gui.set_defaults(run=_gui)


def _add_demo(sub) -> None:
    demo = sub.add_parser(
        "demo",
        help="open the application on a ready demo project with the built-in simulator",
        description="Open the application on a ready demo project: the seed-000 instruments "
        "entered and the simulated receiver running. With --headless, run the same seed-000 "
        "posture test without a window and print its self-verification table.",
    )
    demo.add_argument(
        "--headless",
        action="store_true",
        help="no window: simulate, solve and print the 000 Table 4 style table",
    )
    demo.add_argument("--seed", type=int, default=2020, help="random seed (default 2020)")
    demo.add_argument(
        "--seconds", type=_number(0, inclusive=False), default=2.0, help="capture per posture, s"
    )
    demo.add_argument(
        "--rate", type=_number(0, inclusive=False), default=50.0, help="head rotation rate, Hz"
    )
    demo.add_argument(
        "--jitter-ns",
        type=_number(0, inclusive=True),
        default=10.0,
        help="timing jitter of every pulse, ns",
    )
    demo.add_argument(
        "--geometry-mm",
        type=_number(0, inclusive=True),
        default=0.1,
        help="array calibration error, mm (per axis)",
    )
    demo.add_argument(
        "--dropout",
        type=_number(0, inclusive=True, high=1),
        default=0.01,
        help="fraction of fan crossings missed",
    )
    demo.add_argument(
        "--reflections",
        type=_number(0, inclusive=True, high=1),
        default=0.002,
        help="fraction of crossings mistimed by 2 µs",
    )
    demo.set_defaults(run=lambda args: _demo(args) if args.headless else _gui(args, demo=True))


def _add_simulate_device(sub) -> None:
    """``simulate-device``: every option checked against its range in
    :data:`core.simulator.device.LIMITS` and shown with it in ``--help``."""
    sim = sub.add_parser(
        "simulate-device",
        help="run a simulated receiver on a pseudo-terminal or a TCP port on 127.0.0.1",
        description="A simulated receiver front end speaking the receiver protocol "
        "(docs/receiver-protocol.md) from the seed-000 scene. It prints the port to open, "
        "and stops after --duration, on Ctrl-C or on SIGTERM.",
    )
    for flag, limit, kind, scale, default, metavar, text in _simulator_options():
        unit = "ns" if flag == "--jitter-ns" else None
        default_text = "" if default is None else f", default {default:g}"
        sim.add_argument(
            flag,
            type=_ranged(limit, kind, scale),
            default=default,
            metavar=metavar,
            help=f"{text} [{_shown_range(limit, kind, scale, unit)}{default_text}]",
        )
    sim.add_argument(
        "--posture", type=int, default=0, choices=range(4), help="000 Table 3 row [0 to 3]"
    )
    sim.set_defaults(run=_simulate_device)


def _ranged(limit, kind=float, scale: float = 1.0):
    """An argparse type accepting ``kind`` values whose ``value * scale`` lies in
    ``limit`` (so --jitter-ns is checked against the core's limit in seconds)."""

    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        low, high = limit.low / scale, limit.high / scale
        if not low <= value <= high:  # NaN fails too
            raise argparse.ArgumentTypeError(f"{text} is outside {low:g} to {high:g}")
        return value

    return parse


def _shown_range(limit, kind, scale: float = 1.0, unit: str | None = None) -> str:
    unit = limit.unit if unit is None else unit
    low, high = limit.low / scale, limit.high / scale
    text = f"{int(low)} to {int(high)}" if kind is int else f"{low:g} to {high:g}"
    return text + (f" {unit}" if unit else "")


def _simulator_options() -> list[tuple]:
    """``simulate-device``'s options: (flag, limit, type, scale to the core's unit, default,
    metavar, help), each limit the one :class:`core.simulator.device.SimulatedDevice`
    itself enforces."""
    from core.simulator.device import LIMITS, Limit

    probability = LIMITS["probability"]
    return [
        (
            "--tcp",
            LIMITS["tcp_port"],
            int,
            1.0,
            None,
            "PORT",
            "listen on 127.0.0.1:PORT (0: any free port) instead of a pseudo-terminal",
        ),
        ("--transmitters", LIMITS["transmitters"], int, 1.0, 1, None, "transmitters"),
        ("--receivers", LIMITS["receivers"], int, 1.0, 6, None, "receivers (000 Table 2: 6)"),
        ("--rate", LIMITS["rate_hz"], float, 1.0, 50.0, None, "head rotation rate"),
        ("--seed", Limit(0, 2**32 - 1), int, 1.0, 2020, None, "random seed"),
        ("--tick-hz", LIMITS["tick_hz"], float, 1.0, 100e6, None, "front-end clock"),
        (
            "--jitter-ns",
            LIMITS["timing_jitter_s"],
            float,
            1e-9,
            10.0,
            None,
            "timing jitter of every pulse (1σ)",
        ),
        ("--dropout", probability, float, 1.0, 0.0, None, "probability a fan is missed"),
        (
            "--gross-errors",
            probability,
            float,
            1.0,
            0.0,
            None,
            "probability of a reflection (2 µs)",
        ),
        (
            "--garbage",
            probability,
            float,
            1.0,
            0.0,
            None,
            "probability of junk bytes before a block",
        ),
        (
            "--corrupt",
            probability,
            float,
            1.0,
            0.0,
            None,
            "probability a block is damaged in transit",
        ),
        ("--speed", LIMITS["speed"], float, 1.0, 1.0, None, "simulated seconds per second"),
        (
            "--duration",
            Limit(0.0, 1e7, "s"),
            float,
            1.0,
            0.0,
            "S",
            "stop after S seconds (0: run until Ctrl-C or SIGTERM)",
        ),
        (
            "--report-every",
            Limit(0.1, 3600.0, "s"),
            float,
            1.0,
            5.0,
            "S",
            "seconds between status lines",
        ),
    ]


def _add_report(sub) -> None:
    report = sub.add_parser(
        "report",
        help="write the control-point report and exports of a saved project (headless)",
        description="Write the report (PDF, HTML) and the exports of a saved project, opened "
        "read-only: no lock is taken and nothing in the project changes, so an office can run "
        "it over many projects. Exits with 3 when the project has no accepted docking.",
    )
    report.add_argument("project", help="the project file (.fieldcal)")
    for dest, _kind, text in _REPORT_OUTPUTS:
        flag = ("-o", "--output") if dest == "output" else (f"--{dest}",)
        report.add_argument(*flag, dest=dest, metavar="PATH", help=f"write {text}")
    report.add_argument(
        "--reproduce",
        action="store_true",
        help="also solve every stored result again from the raw events and warn where it "
        "differs (slow on long captures)",
    )
    report.set_defaults(run=_report)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.self_test:
        return _self_test(args)
    if args.command is None:
        args.run = _gui
    try:
        return args.run(args)
    except FieldCalError as error:
        print(f"fieldcal: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())

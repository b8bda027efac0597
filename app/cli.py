"""The ``fieldcal`` command.

``fieldcal demo`` runs the headless demonstration: four postures of the seed-000 receiver
array on one nest point about 9.7 m from the seed-000 transmitter, simulated, solved, and
printed as a self-verification table in the style of 000 Table 4.

Nothing here imports Qt at module level, so the headless commands work without a display.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from core.errors import FieldCalError


def _demo(args: argparse.Namespace) -> int:
    from core import simulate
    from core.resection import resect

    rng = np.random.default_rng(args.seed)
    tx = simulate.seed000_transmitter()
    array = simulate.seed000_array()
    nest, poses = simulate.seed000_nest_postures()
    revolutions = max(2, round(args.seconds * args.rate))
    print("FieldCal demo — single-station resection with the seed-000 receiver array")
    print(f"  transmitter: 000 Table 1;  array: 000 Table 2 ({len(array)} receivers)")
    print(
        f"  simulated: {revolutions} revolutions per posture ({args.seconds:g} s at "
        f"{args.rate:g} Hz), angle noise {args.noise_arcsec:g}″ per revolution, array "
        f"calibration error {args.geometry_mm:g} mm"
    )
    print(f"  true nest point (mm): X {nest[0]:.1f}  Y {nest[1]:.1f}  Z {nest[2]:.1f}")
    print()
    noise = np.radians(args.noise_arcsec / 3600.0)
    rows = []
    for pose in poses:
        angles = simulate.simulate_angles(
            tx, array, pose, rng, sigma=noise, epochs=revolutions, geometry_sigma=args.geometry_mm
        )
        mean = np.mean(angles, axis=0)
        sigma = np.std(angles, axis=0, ddof=1) / np.sqrt(revolutions)
        result = resect(tx, array, mean, sigma=sigma)
        rows.append((result.probe, result.probe_std))

    header = (
        f"{'Posture':>8} {'X':>9} {'Y':>9} {'Z':>9} {'ΔX':>6} {'ΔY':>6} {'ΔZ':>6} {'ΔL':>6}"
        f"  {'σX':>5} {'σY':>5} {'σZ':>5}"
    )
    print("Self-verification (mm), deviations from the true nest point — cf. 000 Table 4")
    print(header)
    print("-" * len(header))
    deltas = []
    for k, (probe, std) in enumerate(rows, start=1):
        d = probe - nest
        deltas.append(d)
        print(
            f"{k:>8} {probe[0]:9.1f} {probe[1]:9.1f} {probe[2]:9.1f} "
            f"{d[0]:6.1f} {d[1]:6.1f} {d[2]:6.1f} {np.linalg.norm(d):6.1f}  "
            f"{std[0]:5.1f} {std[1]:5.1f} {std[2]:5.1f}"
        )
    probes = np.array([p for p, _ in rows])
    deltas = np.abs(np.array(deltas))
    mean = probes.mean(axis=0)
    print("-" * len(header))
    print(
        f"{'Average':>8} {mean[0]:9.1f} {mean[1]:9.1f} {mean[2]:9.1f} "
        f"{deltas[:, 0].mean():6.1f} {deltas[:, 1].mean():6.1f} {deltas[:, 2].mean():6.1f} "
        f"{np.linalg.norm(deltas, axis=1).mean():6.1f}"
    )
    print()
    print("Average row: mean coordinates and mean absolute deviations, as in 000 Table 4.")
    print("σ: standard deviations reported by the solver (a-posteriori, so they include the")
    print("array calibration error that the residuals reveal).")
    print("The paper's measured Table 4 has ΔL of 2.6, 1.8, 0.4 and 1.0 mm (average 1.5 mm).")
    return 0


def _simulate_device(args: argparse.Namespace) -> int:
    import signal
    import threading
    import time

    from core.hardware.device_sim import SimulatedDevice, demo_scene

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
        try:
            while not stop.wait(args.report_every):
                s = device.statistics()
                print(
                    f"  {time.monotonic() - started:7.1f} s  host "
                    f"{'attached' if s.host_attached else 'not attached'}, "
                    f"{s.commands} commands, {s.events_sent} events sent, "
                    f"{s.events_dropped} dropped",
                    flush=True,
                )
                if args.duration and time.monotonic() - started >= args.duration:
                    break
        except KeyboardInterrupt:
            pass
    print("  device stopped.", flush=True)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="fieldcal",
        description="Field calibration of rotary-laser (wMPS / iGPS) transmitters.",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="simulate and solve the seed-000 posture test")
    demo.add_argument("--seed", type=int, default=2020, help="random seed (default 2020)")
    demo.add_argument("--seconds", type=float, default=2.0, help="capture per posture, s")
    demo.add_argument("--rate", type=float, default=50.0, help="head rotation rate, Hz")
    demo.add_argument(
        "--noise-arcsec", type=float, default=6.0, help="angle noise per revolution, arc-seconds"
    )
    demo.add_argument(
        "--geometry-mm", type=float, default=0.1, help="array calibration error, mm (per axis)"
    )
    demo.set_defaults(run=_demo)

    sim = sub.add_parser(
        "simulate-device",
        help="run a simulated receiver on a pseudo-terminal or a TCP port on 127.0.0.1",
        description="A simulated receiver front end speaking the receiver protocol "
        "(docs/receiver-protocol.md) from the seed-000 scene. It prints the port to open.",
    )
    sim.add_argument(
        "--tcp",
        type=int,
        metavar="PORT",
        help="listen on 127.0.0.1:PORT (0: any free port) instead of a pseudo-terminal",
    )
    sim.add_argument("--transmitters", type=int, default=1, help="1 to 8 (default 1)")
    sim.add_argument("--receivers", type=int, default=6, help="3 to 16 (default 6, 000 Table 2)")
    sim.add_argument("--rate", type=float, default=50.0, help="head rotation rate, Hz")
    sim.add_argument("--posture", type=int, default=0, choices=range(4), help="000 Table 3 row")
    sim.add_argument("--seed", type=int, default=2020, help="random seed (default 2020)")
    sim.add_argument("--tick-hz", type=float, default=100e6, help="front-end clock, Hz")
    sim.add_argument("--jitter-ns", type=float, default=10.0, help="timing jitter, ns (1σ)")
    sim.add_argument("--dropout", type=float, default=0.0, help="probability a fan is missed")
    sim.add_argument(
        "--gross-errors", type=float, default=0.0, help="probability of a reflection (2 µs)"
    )
    sim.add_argument(
        "--garbage", type=float, default=0.0, help="probability of junk bytes before a block"
    )
    sim.add_argument(
        "--corrupt", type=float, default=0.0, help="probability a block is damaged in transit"
    )
    sim.add_argument("--speed", type=float, default=1.0, help="simulated seconds per second")
    sim.add_argument("--duration", type=float, default=0.0, help="stop after S seconds (0: never)")
    sim.add_argument("--report-every", type=float, default=5.0, help="seconds between status lines")
    sim.set_defaults(run=_simulate_device)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.run(args)
    except FieldCalError as error:
        print(f"fieldcal: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())

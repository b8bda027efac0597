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
    from core import simulate
    from core.array import ReceiverArray
    from core.capture import PostureCapture
    from core.points import advise_postures, combine_postures
    from core.resection import resect

    rng = np.random.default_rng(args.seed)
    tx = simulate.seed000_transmitter()
    array = simulate.seed000_array(position_sigma=args.geometry_mm)
    nest, poses = simulate.seed000_nest_postures()
    tick_hz = 100e6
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
        events = simulate.simulate_sweep_events(
            tx,
            pose.apply(true_array.positions),
            rng,
            revolutions=revolutions,
            period_s=1.0 / args.rate,
            tick_hz=tick_hz,
            start_s=1.0 + 20.0 * k,
            first_revolution=round(20.0 * k * args.rate),
            timing_jitter_s=args.jitter_ns * 1e-9,
            dropout=args.dropout,
            gross_error_rate=args.reflections,
        )
        capture = PostureCapture(
            range(len(array)), tick_hz, duration_s=args.seconds, names=array.names
        )
        for chunk in np.array_split(events, max(1, round(args.seconds * 10))):  # 0.1 s reads
            capture.add(chunk)
        averaged = capture.result()
        gates = capture.gates()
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


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="fieldcal",
        description="Field calibration of rotary-laser (wMPS / iGPS) transmitters.",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="simulate and solve the seed-000 posture test")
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
    demo.set_defaults(run=_demo)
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

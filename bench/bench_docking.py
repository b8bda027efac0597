"""Docking benchmark: wrong transforms and refusals with blunders, today's code and main's.

Run: ``.venv/bin/python bench/bench_docking.py [sites per class]`` from the repository root.
The scenes are :mod:`bench.docking_cases`; the code at main is read with ``git show
main:core/docking/estimate.py`` and imported beside the current one, so both run on the
same sites in the same process. Prints a table and writes ``bench/results/docking.json``.

A transform is *wrong* when it moves a correct point (one the blunder did not touch) by more
than 5 of its predicted standard deviations; *silent* when it is wrong and nothing says so
(the global test passes and no point is suspected); *refused* when the docking raised a
FieldCal error. "proposal" counts sites where :func:`core.docking.identities.propose`
named the wrong point and the pairing that fits.
"""

from __future__ import annotations

import importlib.util
import json
import pathlib
import subprocess
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

from bench.docking_cases import KINDS, scene
from core.docking import estimate as current
from core.docking import identities
from core.docking.transform import Helmert
from core.errors import FieldCalError

SITES = int(sys.argv[1]) if len(sys.argv) > 1 else 100


def main_module():
    """core/docking/estimate.py as it is at main, imported under another name."""
    text = subprocess.run(
        ["git", "show", "main:core/docking/estimate.py"],
        check=True,
        capture_output=True,
        text=True,
        cwd=pathlib.Path(__file__).resolve().parents[1],
    ).stdout
    path = pathlib.Path(tempfile.mkdtemp()) / "estimate_at_main.py"
    path.write_text(text)
    spec = importlib.util.spec_from_file_location("estimate_at_main", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def verdict(result, source, truth, wrong) -> str:
    good = [k for k, i in enumerate(source.ids) if i not in wrong]
    x = source.coordinates[good]
    # The a-priori covariance: a blunder inflates σ̂0², and with it the a-posteriori one.
    apriori = Helmert(
        result.rotation, result.translation, result.scale, True, result.covariance_apriori
    )
    moved, cov = apriori.apply_with_covariance(x, np.zeros((len(x), 3, 3)))
    shift = moved - truth.apply(x)
    z = np.linalg.norm(shift, axis=1) / np.sqrt(np.trace(cov, axis1=1, axis2=2))
    if not z.max() > 5.0:
        return "right"
    flagged = result.global_test_p < result.alpha or result.suspect is not None
    flagged = flagged or bool(getattr(result, "suspects", ()))
    return "flagged" if flagged else "silent"


def main() -> None:
    old = main_module()
    variants = (
        ("main, least squares", old, {"robust": False}),
        ("main, robust (IGG)", old, {"robust": True}),
        ("now, least squares", current, {"robust": False}),
        ("now, robust (consensus)", current, {"robust": True}),
        ("now, robust='igg' (the GUI)", current, {"robust": "igg"}),
    )
    table: dict = {}
    timing: dict = {name: [] for name, _, _ in variants}
    proposals: dict = {}
    for kind in ("clean", *KINDS):
        rng = np.random.default_rng(3)
        counts = {name: {"silent": 0, "flagged": 0, "refused": 0} for name, _, _ in variants}
        found = 0
        for _ in range(SITES):
            source, control, truth, wrong = scene(kind, rng)
            for name, module, options in variants:
                t = time.perf_counter()
                try:
                    result = module.dock(source, control, **options)
                except FieldCalError:
                    counts[name]["refused"] += 1
                    continue
                finally:
                    timing[name].append(time.perf_counter() - t)
                outcome = verdict(result, source, truth, wrong)
                if outcome != "right":
                    counts[name][outcome] += 1
            found += _proposal_found(source, control, wrong)
        table[kind] = counts
        proposals[kind] = found
        print(f"{kind} done", file=sys.stderr, flush=True)

    print(f"Docking benchmark — {SITES} sites per class, 6–10 points, σ 0.5 mm / 1 mm")
    header = f"{'class':14s}" + "".join(f"{name[:25]:>26s}" for name, _, _ in variants)
    print(header + f"{'proposal':>10s}")
    print(f"{'':14s}" + f"{'silent/flagged/refused':>26s}" * len(variants))
    for kind, counts in table.items():
        cells = "".join(
            f"{c['silent']:>12d}/{c['flagged']:>5d}/{c['refused']:>7d}" for c in counts.values()
        )
        print(f"{kind:14s}{cells}{proposals[kind]:>10d}")
    print()
    print(f"{'one docking call':30s} {'median ms':>10s} {'p95 ms':>10s}")
    for name, samples in timing.items():
        v = np.array(samples) * 1e3
        print(f"{name:30s} {np.median(v):10.1f} {np.percentile(v, 95):10.1f}")
    out = {
        "sites_per_class": SITES,
        "counts": table,
        "proposals": proposals,
        "median_ms": {name: float(np.median(v) * 1e3) for name, v in timing.items()},
    }
    path = pathlib.Path(__file__).parent / "results" / "docking.json"
    path.parent.mkdir(exist_ok=True)
    path.write_text(json.dumps(out, indent=2))


def _proposal_found(source, control, wrong) -> int:
    if not wrong:
        return 0
    report = identities.propose(source, control)
    named = {old for p in report.proposals for old, _ in p.renames}
    named |= {p.measured for p in report.proposals}
    return int(set(wrong) <= named)


if __name__ == "__main__":
    main()

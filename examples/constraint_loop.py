"""The constraint loop of runs' diversity phases, measured from their records: how noisy the moving averages vbar are
from one iteration to the next, how long a noisy reading persists, how long the policy takes to answer a change of
sigma(mu), and where the ratios and multipliers stood (``dominic_newton.viz.curves.constraint_loop``).

    python examples/constraint_loop.py runs/sweep/*/                  # one table row per run and group
    python examples/constraint_loop.py docs/runs/2026-12-24_fidelity/*/ --last 300

Reads each run directory's ``metrics.jsonl`` (or ``.jsonl.gz``) and the optimality ratios alpha from its
``config.yaml``. The choice of ``--schedule.feasible-window`` and of a constraint margin rests on these figures
(docs/method.md, "The run's output").
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import yaml

from dominic_newton.metrics import read_records
from dominic_newton.viz.curves import LOOP_TREND, SETTLE_WINDOW, constraint_loop


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="constraint_loop.py", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    p.add_argument("runs", nargs="+", help="run directories")
    p.add_argument("--last", type=int, default=SETTLE_WINDOW, help="late diversity iterations the noise covers")
    p.add_argument("--trend", type=int, default=LOOP_TREND, help="the trend's centred moving average [iterations]")
    args = p.parse_args(sys.argv[1:] if argv is None else argv)
    for flag, value, low in (("--last", args.last, args.trend + 2), ("--trend", args.trend, 3)):
        if value < low:
            print(f"constraint_loop.py: error: {flag}: got {value}, allowed: an integer >= {low}", file=sys.stderr)
            return 2
    header = ("run", "group", "noise", "corr. time", "response lag (corr.)", "ratio mean / min", "sigma mean [range]")
    rows = []
    records_of = {run: read_records(run) for run in map(Path, args.runs) if (run / "config.yaml").is_file()}
    runs = [run for run, records in records_of.items() if records]
    if not runs:
        print(f"constraint_loop.py: error: RUN: none of {' '.join(args.runs)} holds metrics.jsonl(.gz) and config.yaml",
              file=sys.stderr)  # fmt: skip
        return 2
    for other in sorted(set(map(Path, args.runs)) - set(runs)):  # a sweep's plots/ beside its members, say
        print(f"constraint_loop.py: {other} holds no run (metrics.jsonl and config.yaml): left out", file=sys.stderr)
    for run in runs:
        records = records_of[run]
        alpha = yaml.safe_load((run / "config.yaml").read_text())["dominic"]["alpha"]
        for g, m in constraint_loop(records, alpha, last=args.last, trend=args.trend).items():
            if m is None:
                rows.append((run.name, g, "-", "-", "-", "-", "-"))
                continue
            tau = "-" if m["correlation_time"] is None else str(m["correlation_time"])
            rows.append((
                run.name, g, f"{m['noise']:.4f}", tau, f"{m['response_lag']} ({m['response_correlation']:.2f})",
                f"{m['ratio_mean']:.3f} / {m['ratio_min']:.3f}",
                f"{m['sigma_mean']:.2f} [{m['sigma_min']:.2f}, {m['sigma_max']:.2f}]",
            ))  # fmt: skip
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    print("\n".join([*lines, *("| " + " | ".join(r) + " |" for r in rows)]))
    return 0


if __name__ == "__main__":
    sys.exit(main())

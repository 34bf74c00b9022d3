"""Training curves of a run directory (success, returns, constraints per skill, sigma(mu), diversity, reward terms),
or of several runs side by side.

    python examples/plot_run.py runs/<run>                 # PNGs into runs/<run>/plots
    python examples/plot_run.py pretrained/paper --out docs/img --smooth 20
    python examples/plot_run.py runs/l0_small runs/l0_large --out plots/l0   # compare_*.png, one colour per run

Reads ``metrics.jsonl`` and the optimality ratios alpha from ``config.yaml``; ``dominic_newton.viz.curves`` lists
the figures.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import tyro
import yaml


@dataclass(kw_only=True)
class PlotArgs:
    """Plot the training curves of a run, or compare several runs."""

    run_dirs: tyro.conf.Positional[tuple[str, ...]]
    """One run directory (with metrics.jsonl or metrics.jsonl.gz, and config.yaml), or several to set side by side."""
    out: str | None = None
    """Folder for the PNGs (default: <run-dir>/plots for one run, plots_compare for several)."""
    smooth: int = 10
    """Moving-average window of the episode statistics [iterations], >= 1."""


def read_run(run: Path) -> tuple[list[dict], list[float]]:
    """A run directory's metrics.jsonl (or an archived run's metrics.jsonl.gz) records and its alpha (1 per group
    where config.yaml is missing)."""
    from dominic_newton.metrics import read_records

    records = read_records(run)
    if not records:
        raise ValueError(f"run_dirs: {run} has no metrics.jsonl (pass run directories)")
    config = run / "config.yaml"
    alpha = yaml.safe_load(config.read_text())["dominic"]["alpha"] if config.is_file() else [1.0, 1.0, 1.0]
    return records, alpha


def main(args: PlotArgs) -> list[Path]:
    from dominic_newton.viz.curves import plot_run_comparison, plot_training_curves

    if not args.run_dirs:
        raise ValueError("run_dirs: got none, allowed: one or more run directories")
    if args.smooth < 1:
        raise ValueError(f"--smooth: got {args.smooth}, allowed: an integer >= 1")
    runs = [Path(r) for r in args.run_dirs]
    data = [read_run(run) for run in runs]
    if len(runs) == 1:
        (records, alpha), run = data[0], runs[0]
        written = plot_training_curves(records, alpha, args.out or run / "plots", smooth=args.smooth)
        print(f"{len(records)} iterations; wrote " + ", ".join(str(p) for p in written))
        return written
    # a run's label is its directory's name, or the path as given where two runs share a name
    names = [run.name for run in runs]
    labels = [n if names.count(n) == 1 else str(run) for n, run in zip(names, runs, strict=True)]
    if len(set(labels)) < len(labels):
        raise ValueError(f"run_dirs: got {list(args.run_dirs)}, allowed: different run directories")
    runs_by_label = dict(zip(labels, data, strict=True))
    written = plot_run_comparison(runs_by_label, args.out or "plots_compare", smooth=args.smooth)
    print(f"{len(runs)} runs ({', '.join(labels)}); wrote " + ", ".join(str(p) for p in written))
    return written


if __name__ == "__main__":
    try:
        main(tyro.cli(PlotArgs))
    except ValueError as err:
        print(f"plot_run.py: error: {err}", file=sys.stderr)
        sys.exit(2)

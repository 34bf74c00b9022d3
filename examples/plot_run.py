"""Training curves of a run directory: success, returns, constraints per skill, sigma(mu), diversity, reward terms.

    python examples/plot_run.py runs/<run>                 # PNGs into runs/<run>/plots
    python examples/plot_run.py pretrained/paper --out docs/img --smooth 20

Reads ``metrics.jsonl`` and the optimality ratios alpha from ``config.yaml``; ``dominic_newton.viz.curves`` lists
the figures.
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from pathlib import Path

import tyro
import yaml


@dataclass(kw_only=True)
class PlotArgs:
    """Plot the training curves of a run."""

    run_dir: tyro.conf.Positional[str]
    """A run directory (with metrics.jsonl and config.yaml)."""
    out: str | None = None
    """Folder for the PNGs (default: <run-dir>/plots)."""
    smooth: int = 10
    """Moving-average window of the episode statistics [iterations], >= 1."""


def main(args: PlotArgs) -> list[Path]:
    from dominic_newton.viz.curves import plot_training_curves

    run = Path(args.run_dir)
    metrics = run / "metrics.jsonl"
    if not metrics.is_file():
        raise ValueError(f"run_dir: {run} has no metrics.jsonl (pass a run directory)")
    if args.smooth < 1:
        raise ValueError(f"--smooth: got {args.smooth}, allowed: an integer >= 1")
    records = [json.loads(line) for line in metrics.read_text().splitlines() if line.strip()]
    config = run / "config.yaml"
    alpha = yaml.safe_load(config.read_text())["dominic"]["alpha"] if config.is_file() else [1.0, 1.0, 1.0]
    written = plot_training_curves(records, alpha, args.out or run / "plots", smooth=args.smooth)
    print(f"{len(records)} iterations; wrote " + ", ".join(str(p) for p in written))
    return written


if __name__ == "__main__":
    try:
        main(tyro.cli(PlotArgs))
    except ValueError as err:
        print(f"plot_run.py: {err}", file=sys.stderr)
        sys.exit(2)

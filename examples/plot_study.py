"""The controllability study's figure (paper, Fig. vdw) from ``examples/study.py``'s output.

One panel per varied ratio: each run is a pie at (diversity, return of the varied group as a percentage of the
expert's), its three sectors coloured by the run's (alpha_t, alpha_r, alpha_s), l0 written beside it. Writes
STUDY_DIR/study.png and prints the table of measured diversity and per-group return percentages.

  python examples/plot_study.py runs/study
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

PROG = "plot_study.py"
GROUPS = ("task", "regularizer", "style")
PANEL_TITLES = {"alpha_t": "[*, 0.7, 0.9]", "alpha_r": "[0.5, *, 0.7]", "alpha_s": "[0.5, 0.7, *]"}
PANELS_VARIED = {"alpha_t": 0, "alpha_r": 1, "alpha_s": 2}  # the index of the varied group


def pie_markers(sectors: int = 3, points: int = 16) -> list[np.ndarray]:
    """Marker vertices of ``sectors`` equal pie wedges (matplotlib scales a path marker to its size)."""
    out = []
    for k in range(sectors):
        t = np.linspace(2 * np.pi * k / sectors, 2 * np.pi * (k + 1) / sectors, points) + np.pi / 2
        out.append(np.vstack([[0.0, 0.0], np.column_stack([np.cos(t), np.sin(t)]), [0.0, 0.0]]))
    return out


def table(members: list[dict]) -> str:
    lines = [f"{'run':<28} {'diversity':>9} " + " ".join(f"{g + ' %':>13}" for g in GROUPS)]
    for m in members:
        r = m.get("result") or {}
        div = r.get("diversity")
        pct = r.get("return_percent") or {}
        cells = " ".join(f"{'-' if pct.get(g) is None else f'{pct[g]:.1f}':>13}" for g in GROUPS)
        lines.append(f"{m['name']:<28} {'-' if div is None else f'{div:.3f}':>9} {cells}")
    return "\n".join(lines)


def plot(study: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [p for p in PANEL_TITLES if any(p in m["panels"] for m in study["members"])]
    fig, axes = plt.subplots(1, len(panels), figsize=(5 * len(panels), 4.2), squeeze=False)
    cmap, markers = plt.get_cmap("viridis"), pie_markers()
    for ax, panel in zip(axes[0], panels, strict=True):
        for m in study["members"]:
            r = m.get("result") or {}
            if panel not in m["panels"] or r.get("diversity") is None:
                continue
            group = GROUPS[m["panels"][panel]]
            y = (r.get("return_percent") or {}).get(group)
            if y is None:
                continue
            x = r["diversity"]
            for marker, alpha in zip(markers, m["alpha"], strict=True):
                ax.scatter([x], [y], marker=marker, s=500, color=cmap((alpha - 0.4) / 0.6), edgecolors="k", lw=0.3)
            ax.annotate(f"l0={m['l0']:g}", (x, y), textcoords="offset points", xytext=(12, 6), fontsize=8)
        ax.set_title(f"alpha = {PANEL_TITLES[panel]}")
        ax.set_xlabel("diversity")
        ax.set_ylabel(f"{GROUPS[PANELS_VARIED[panel]]} return [% of expert]")
        ax.grid(alpha=0.3)
    sm = plt.cm.ScalarMappable(cmap=cmap, norm=plt.Normalize(0.4, 1.0))
    fig.colorbar(sm, ax=axes[0].tolist(), label="alpha (sectors: task, regularizer, style)")
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog=PROG, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("study_dir", help="a directory written by examples/study.py")
    args = p.parse_args(sys.argv[1:] if argv is None else list(argv))
    path = Path(args.study_dir) / "study.json"
    if not path.is_file():
        print(f"{PROG}: error: STUDY_DIR: no study.json in {args.study_dir}", file=sys.stderr)
        return 2
    study = json.loads(path.read_text())
    print(table(study["members"]))
    plot(study, path.with_name("study.png"))
    print(f"{PROG}: wrote {path.with_name('study.png')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

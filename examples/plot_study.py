"""The controllability study's figure (paper, Fig. vdw) from ``examples/study.py``'s output.

One panel per varied ratio: each run is a pie at (diversity, return of the varied group as a percentage of the
expert's), its three sectors coloured by the run's (alpha_t, alpha_r, alpha_s), l0 written beside it. Writes
STUDY_DIR/study.png, the same data as a Rerun recording STUDY_DIR/study.rrd, and prints the table of measured diversity
and per-group return percentages.

  python examples/plot_study.py runs/study
  rerun runs/study/study.rrd

In the recording, ``study/<panel>`` is one 2D view per panel: ``runs`` the points (labelled with l0 and their values),
``pies/<run>`` each run's three sectors as outlines coloured like the figure's, ``axes`` the two corners of the
panel's ranges. A 2D view draws both axes at one scale and +y downwards, so each panel is scaled to the unit square
and stored as (x, -y); the labels carry the measured values. ``study/table`` is the table.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

PROG = "plot_study.py"
PIE_RADIUS = 0.04  # of a panel's unit square, in the recording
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


def alpha_color(alpha: float) -> tuple[float, float, float, float]:
    """The colour of an optimality ratio (viridis over [0.4, 1.0]), RGBA in [0, 1]: the figure's and the recording's."""
    from matplotlib import colormaps

    return colormaps["viridis"]((alpha - 0.4) / 0.6)


def panels(study: dict) -> dict[str, list[tuple[dict, float, float]]]:
    """Each panel present in the study with its points: (member, diversity, return of the varied group in % of the
    expert's), members without both values left out."""
    out = {}
    for panel in PANEL_TITLES:
        if not any(panel in m["panels"] for m in study["members"]):
            continue
        out[panel] = []
        for m in study["members"]:
            r = m.get("result") or {}
            if panel not in m["panels"] or r.get("diversity") is None:
                continue
            y = (r.get("return_percent") or {}).get(GROUPS[m["panels"][panel]])
            if y is not None:
                out[panel].append((m, r["diversity"], y))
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

    points = panels(study)
    fig, axes = plt.subplots(1, len(points), figsize=(5 * len(points), 4.2), squeeze=False, layout="constrained")
    markers = pie_markers()
    for ax, (panel, runs) in zip(axes[0], points.items(), strict=True):
        for m, x, y in runs:
            for marker, alpha in zip(markers, m["alpha"], strict=True):
                ax.scatter([x], [y], marker=marker, s=500, color=alpha_color(alpha), edgecolors="k", lw=0.3)
            ax.annotate(f"l0={m['l0']:g}", (x, y), textcoords="offset points", xytext=(12, 6), fontsize=8)
        ax.set_title(f"alpha = {PANEL_TITLES[panel]}")
        ax.set_xlabel("diversity")
        ax.set_ylabel(f"{GROUPS[PANELS_VARIED[panel]]} return [% of expert]")
        ax.grid(alpha=0.3)
        ax.margins(0.12)  # room for the pies at the panel's edges
    sm = plt.cm.ScalarMappable(cmap=plt.get_cmap("viridis"), norm=plt.Normalize(0.4, 1.0))
    fig.colorbar(sm, ax=axes[0].tolist(), label="alpha (sectors: task, regularizer, style)")
    fig.savefig(path, dpi=120)
    plt.close(fig)


def record(study: dict, path: Path) -> None:
    """The figure's data as a Rerun recording at ``path`` (see the module docstring for its entities)."""
    import rerun as rr
    import rerun.blueprint as rrb

    from dominic_newton.viz.recording import close_recording, open_recording

    def rgba(alpha: float) -> list[int]:
        return [round(255 * c) for c in alpha_color(alpha)]

    points = panels(study)
    views = [rrb.Spatial2DView(origin=f"study/{p}", name=f"alpha = {PANEL_TITLES[p]}") for p in points]
    blueprint = rrb.Blueprint(rrb.Horizontal(*views, rrb.TextDocumentView(origin="study/table", name="Table")))
    rec = open_recording(path, mode="save", blueprint=blueprint)
    wedges = [w * [1.0, -1.0] for w in pie_markers()]
    for panel, runs in points.items():
        if not runs:
            continue
        group, varied = GROUPS[PANELS_VARIED[panel]], PANELS_VARIED[panel]
        xy = np.array([(x, y) for _, x, y in runs])
        lo, hi = xy.min(axis=0), xy.max(axis=0)
        screen = (xy - lo) / np.maximum(hi - lo, 1e-9) * [1.0, -1.0]  # the unit square, +y up on screen
        corners = [f"diversity {x:.3g}, {group} {y:.1f} %" for x, y in (lo, hi)]
        rec.log(
            f"study/{panel}/axes", rr.Points2D([[0.0, 0.0], [1.0, -1.0]], labels=corners, show_labels=True), static=True
        )
        labels = [f"l0={m['l0']:g}: diversity {x:.3g}, {group} {y:.1f} %" for m, x, y in runs]
        colors = [rgba(m["alpha"][varied]) for m, _, _ in runs]
        rec.log(
            f"study/{panel}/runs",
            rr.Points2D(screen, colors=colors, labels=labels, radii=0.01, show_labels=True),
            static=True,
        )
        for (m, _, _), centre in zip(runs, screen, strict=True):
            sectors = rr.LineStrips2D([centre + PIE_RADIUS * w for w in wedges], colors=[rgba(a) for a in m["alpha"]])
            rec.log(f"study/{panel}/pies/{m['name']}", sectors, static=True)
    text = f"```\n{table(study['members'])}\n```"
    rec.log("study/table", rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN), static=True)
    close_recording(rec)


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
    record(study, path.with_name("study.rrd"))
    print(f"{PROG}: wrote {path.with_name('study.png')} and {path.with_name('study.rrd')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

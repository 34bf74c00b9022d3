"""Reports: the summaries as plain text that reads the same in a terminal, a file or a CI log: the per-skill table
(:func:`format_summary`), the sentence on how the episodes ended (:func:`format_outcomes`), lines broken between
phrases (:func:`fit_lines`) and the table layout itself (:func:`text_table`, which sim2sim's comparison uses too).
"""

from __future__ import annotations

import re
from collections.abc import Sequence

import numpy as np

from dominic_newton.terrains.geometry import BOX_SIDES

from .summaries import EpisodeOutcomes, SkillSummary


def format_outcomes(o: EpisodeOutcomes, *, radius: float) -> str:
    """One sentence over every episode: how many reached the target and when they first came within ``radius``,
    how many fell (over a box or elsewhere) and when, how many were short at the time-out and by how much."""

    def span(x: np.ndarray, unit: str, digits: int = 2) -> str:
        return f"{x.min():.{digits}f}-{x.max():.{digits}f} {unit}" if x.size else "-"

    n = o.reached.size
    parts = [f"{int(o.reached.sum())} of {n} reached the target"]
    if o.reached.any():
        arrived = o.arrival_s[o.reached & np.isfinite(o.arrival_s)]
        parts[0] += f" (first within {radius:g} m at {span(arrived, 's')}, median {np.median(arrived):.2f} s)"
    parts.append(
        f"{int(o.fell.sum())} fell ({int(o.fell_on_box.sum())} over a box) at {span(o.end_s[o.fell], 's')}"
        if o.fell.any()
        else "0 fell"
    )
    short = o.final_distance[o.short]
    verb = "was" if short.size == 1 else "were"
    parts.append(f"{short.size} {verb} short at the time-out" + (f", {span(short, 'm')} away" if short.size else ""))
    return "episodes: " + "; ".join(parts)


def fit_lines(text: str, width: int = 80, indent: str = "  ") -> str:
    """``text`` in lines of at most ``width`` characters, broken after a "; " or ", " and never inside a phrase (a
    phrase longer than a line keeps its own line); continuation lines start with ``indent``. Plain text that reads
    the same in a terminal, a file or a CI log, where a terminal's own wrapping would cut phrases."""
    lines: list[str] = []
    for para in text.split("\n"):
        line = ""
        for phrase in re.split(r"(?<=[;,]) ", para):
            room = line + (" " if line else "") + phrase
            if line and len(room) > width:
                lines.append(line)
                room = indent + phrase
            line = room
        lines.append(line)
    return "\n".join(lines)


def _fmt_value(v: float, pct: bool) -> str:
    """A value or percentage for the table; "-" for NaN / inf."""
    if not np.isfinite(v):
        return "-"
    return f"{v:.0f}%" if pct else f"{v:.2f}"


def format_summary(rows: list[SkillSummary], group_names: tuple[str, ...]) -> str:
    """The table of :func:`summarize_skills` rows as plain text (one line per skill and one for all): fixed-width
    columns under short headers, about 80 columns for three reward groups, so it reads the same in a terminal, a
    file or a CI log. Columns: ``success`` (share of seeds that ended within the reach radius), ``dist`` (mean final
    distance [m]), one column per reward group (the value in % of the expert's v*, or the value without v*), the
    episodes that passed the box ``over`` / ``left`` / ``right`` / ``none``, ``psi nn`` (distance from the skill's
    psi to the nearest other skill's)."""
    pct = bool(rows) and rows[0].value_pct is not None
    header = ["skill", "success", "dist", *group_names, *BOX_SIDES, "psi nn"]

    def cells(name: str, success_rate, dist, values, sides, psi) -> list[str]:
        return [
            name,
            f"{100 * success_rate:.0f}%",
            f"{dist:.2f}",
            *[_fmt_value(v, pct) for v in values],
            *[str(sides[s]) if sides is not None else "-" for s in BOX_SIDES],
            psi,
        ]

    lines = [
        cells(
            str(r.skill),
            r.success_rate,
            r.final_distance_mean,
            r.value_pct if pct else r.value,
            r.sides,
            "-" if r.psi_nearest is None else f"{r.psi_nearest:.3f}",
        )
        for r in rows
    ]
    if rows:
        nearest = [r.psi_nearest for r in rows if r.psi_nearest is not None]
        sides = {s: sum(r.sides[s] for r in rows) for s in BOX_SIDES} if rows[0].sides is not None else None
        lines.append(
            cells(
                "all",
                np.mean([r.success_rate for r in rows]),
                np.mean([r.final_distance_mean for r in rows]),
                np.mean([r.value_pct if pct else r.value for r in rows], axis=0),
                sides,
                f"{np.mean(nearest):.3f}" if nearest else "-",
            )
        )
    side_cols = range(3 + len(group_names), 3 + len(group_names) + len(BOX_SIDES))
    return text_table(header, lines[:-1], footer=lines[-1:], tight=side_cols)


def text_table(
    header: Sequence[str],
    rows: Sequence[Sequence[str]],
    *,
    footer: Sequence[Sequence[str]] = (),
    tight=(),
    labels: int = 1,
) -> str:
    """Rows of cells as plain text, nothing cut: the first ``labels`` columns left-aligned, the others right-aligned
    under their header, each as wide as its widest cell; two spaces between columns, one between neighbours both in
    ``tight`` (column indices); a rule of dashes, as wide as the header line, before the ``footer`` rows (if any)."""
    table = [header, *rows, *footer]
    if any(len(row) != len(header) for row in table):
        raise ValueError(f"every row must have the header's {len(header)} cells")
    widths = [max(len(row[k]) for row in table) for k in range(len(header))]

    def join(row: Sequence[str]) -> str:
        out = row[0].ljust(widths[0])
        for k in range(1, len(row)):
            cell = row[k].ljust(widths[k]) if k < labels else row[k].rjust(widths[k])
            out += (" " if k - 1 in tight and k in tight else "  ") + cell
        return out.rstrip()

    text = [join(header), *map(join, rows)]
    if footer:
        text += ["-" * len(join(header)), *map(join, footer)]
    return "\n".join(text)


def sweep_table(sweep: dict, evaluations: dict[str, dict[str, dict]]) -> str:
    """A sweep's members in one markdown table: their flags; from each member's ``play_skills`` evaluations
    (``evaluations[member][terrain]``, the eval.json of 'eval_box' and 'boxes' where given, and of 'last_eval_box',
    the last iterate at the box) the success over every episode and of the worst skill, the skills that pass the box
    left or right in most of their episodes and the discounted returns in % of v*; and from ``sweep.json``'s summary
    the training success, the diversity, the best feasible iterate (its iteration and diversity, "none" where it had
    none), the share of the last iterations in which the worst and the best skill met all their constraints, per
    group the lowest share of a skill meeting that group's, and the worst skill's swing of each group's ratio
    vbar / (alpha v*)."""

    def pct(x) -> str:
        return "-" if x is None else f"{100 * x:.0f} %"

    header = (
        "member",
        "flags",
        "box: success (worst skill)",
        "box: skills left / right",
        "box: return % (task / reg. / style)",
        "tiles: success",
        "box, last iterate: success (worst skill)",
        "training success",
        "diversity",
        "best feasible iterate (diversity)",
        "all constraints met: worst / best skill",
        "each group met: lowest skill (task / reg. / style)",
        "worst swing (task / reg. / style)",
    )
    rows = []
    for member in sweep["members"]:
        name, result = member["name"], member.get("result") or {}
        box, tiles = evaluations.get(name, {}).get("eval_box"), evaluations.get(name, {}).get("boxes")
        cells = [f"`{name}`", f"`{' '.join(member['flags'])}`" if member["flags"] else "(the start's configuration)"]
        if box:
            skills = box["skills"]
            rates = [s["success_rate"] for s in skills]
            cells.append(f"{pct(_mean_over_episodes(skills))} ({pct(min(rates))})")
            cells.append(" / ".join(str(sum(_most_pass(s, side) for s in skills)) for side in ("left", "right")))
            cells.append(" / ".join(f"{np.mean([s['value_pct'][j] for s in skills]):.0f}" for j in range(3)))
        else:
            cells += ["-", "-", "-"]
        cells.append(pct(_mean_over_episodes(tiles["skills"])) if tiles else "-")
        last = evaluations.get(name, {}).get("last_eval_box")
        if last:
            rates = [s["success_rate"] for s in last["skills"]]
            cells.append(f"{pct(_mean_over_episodes(last['skills']))} ({pct(min(rates))})")
        else:
            cells.append("-")
        cells.append(pct(result.get("success_rate_last_50")))
        cells.append("-" if result.get("diversity") is None else f"{result['diversity']:.2f}")
        best = result.get("best_feasible", "-")  # not in the sweep.json of sweeps before 2026-12-24
        if best not in ("-", None):
            best = f"{best['iteration'] + 1} ({best['diversity']:.2f})"
        cells.append(best or "none")
        settling = result.get("settling")
        if settling:
            met = settling["met_share"]
            cells.append(f"{pct(min(met))} / {pct(max(met))} of {settling['records']}")
            by_group = settling.get("group_met_share")  # not in the sweep.json of sweeps before 2026-12-23
            cells.append(" / ".join(pct(x) for x in by_group) if by_group else "-")
            cells.append(" / ".join(f"{s:.2f}" for s in settling["worst_swing"]))
        else:
            cells += ["-", "-", "-"]
        rows.append(cells)
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    return "\n".join([*lines, *("| " + " | ".join(r) + " |" for r in rows)])


def _mean_over_episodes(skills: list[dict]) -> float:
    """The success rate over every episode of the skills (each skill's rate weighted by its episodes)."""
    episodes = [len(s["episodes"]) for s in skills]
    return sum(s["success_rate"] * n for s, n in zip(skills, episodes, strict=True)) / sum(episodes)


def _most_pass(skill: dict, side: str) -> bool:
    """Whether more than half of the skill's episodes pass the box on ``side``."""
    return skill["sides"] is not None and 2 * skill["sides"][side] > len(skill["episodes"])

"""One skill palette for every view: Rerun recordings, matplotlib figures and the printed table.

The first seven colours are the paper's (``\\legendskills`` in the LaTeX source: blue, green, brown, orange, red,
purple, cyan); the rest extend it so that at least twelve skills stay distinguishable. Skill ``k`` always gets
``SKILL_COLORS_HEX[k % len(SKILL_COLORS_HEX)]``.
"""

from __future__ import annotations

SKILL_COLORS_HEX: tuple[str, ...] = (
    "#5d81b5",  # blue (paper)
    "#8eb031",  # green (paper)
    "#c46e1a",  # brown (paper)
    "#e09b24",  # orange (paper)
    "#eb6235",  # red (paper)
    "#8678b2",  # purple (paper)
    "#5c9dc7",  # cyan (paper)
    "#d17fb5",  # pink
    "#3aa39a",  # teal
    "#7f7f7f",  # grey
    "#b5a22d",  # olive
    "#2e4a7d",  # navy
)
"""Hex colours, one per skill (cycled beyond 12 skills)."""


def skill_color_hex(skill: int) -> str:
    """Hex colour ``"#rrggbb"`` of skill ``skill`` (>= 0)."""
    if skill < 0:
        raise ValueError(f"skill must be >= 0, got {skill}")
    return SKILL_COLORS_HEX[skill % len(SKILL_COLORS_HEX)]


def skill_color_rgb(skill: int) -> tuple[int, int, int]:
    """Colour of skill ``skill`` as 8-bit ``(r, g, b)``."""
    h = skill_color_hex(skill)
    return int(h[1:3], 16), int(h[3:5], 16), int(h[5:7], 16)

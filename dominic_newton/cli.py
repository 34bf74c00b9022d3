"""The command line of a training configuration: ``TrainCfg`` fields as flags (``--env.sigma-torque 200``), parsed by
tyro on top of a base configuration, with tyro's boxed error message turned into one line."""

from __future__ import annotations

import contextlib
import io
import re
import sys

import tyro

from .train_cfg import TrainCfg

__all__ = ["flags_cfg"]


def flags_cfg(argv: list[str], *, default: TrainCfg, prog: str, description: str | None = None) -> TrainCfg:
    """``default`` edited by the flags ``argv``. tyro documents every field in ``--help`` (and exits after printing
    it) and rejects unknown flags, unknown choices and unparsable values: ValueError with its message as one line."""
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err):
            return tyro.cli(TrainCfg, args=argv, default=default, prog=prog, description=description)
    except SystemExit as e:
        if e.code not in (0, None):
            raise ValueError(_one_line(err.getvalue())) from None
        sys.stderr.write(err.getvalue())
        raise


def _one_line(boxed: str) -> str:
    """A tyro / rich error box as one line: its first paragraph, plus the flags of a "Perhaps you meant" paragraph.
    tyro draws the box in Unicode, its title in the top border, or where stdout is not UTF-8 in ASCII, its title on a
    line of its own above a rule of dashes."""
    paragraphs, current = [], []
    for line in boxed.splitlines():
        text = line.strip().strip("\u2502\u256d\u256e\u2570\u256f").strip()
        if not text or text.startswith("\u2500") or set(text) == {"-"}:  # a blank line, a border or a rule
            if current:
                paragraphs.append(current)
                current = []
            continue
        current.append(text)
    if current:
        paragraphs.append(current)
    if "\u2500" not in boxed:  # the ASCII box: the first paragraph is its title
        paragraphs = paragraphs[1:]
    if not paragraphs:
        return "invalid command line (see --help)"
    message = " ".join(" ".join(paragraphs[0]).split())
    # a config's own check raised inside tyro ("Error parsing env: --env.x: got ..."): keep our message
    message = re.sub(r"^Error parsing [\w.-]+: (?=--)", "", message)
    for par in paragraphs[1:]:
        if par[0].lower().startswith("perhaps you meant"):
            flags = [t.split()[0] for t in par[1:] if t.startswith("-")]
            if flags:
                message += f" (perhaps you meant {', '.join(flags)})"
    return message

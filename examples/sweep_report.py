"""A sweep's members side by side, as the markdown table of docs/results.md: each member's training summary, from its
records (``MEMBER/metrics.jsonl`` or ``.jsonl.gz``; sweep.json's summary where a member has none) over the
iterations sweep.json's summary covered, and its CPU evaluation, read from ``MEMBER/eval_eval_box.json`` and
``MEMBER/eval_boxes.json`` (play_skills.py's eval.json of the member's output, its best feasible iterate, at the
evaluation box and on random tiles) and ``MEMBER/eval_last_eval_box.json`` (its last iterate at the box); a missing
one leaves its cells empty.

    for m in rep pid; do
      python examples/play_skills.py runs/sweep/$m --seeds 16 --out-dir /tmp/e
      cp /tmp/e/eval.json runs/sweep/$m/eval_eval_box.json
      python examples/play_skills.py runs/sweep/$m --seeds 16 --terrain boxes --out-dir /tmp/e
      cp /tmp/e/eval.json runs/sweep/$m/eval_boxes.json
      python examples/play_skills.py runs/sweep/$m --last --seeds 16 --out-dir /tmp/e
      cp /tmp/e/eval.json runs/sweep/$m/eval_last_eval_box.json
    done
    python examples/sweep_report.py runs/sweep
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import yaml

from dominic_newton.evaluation.reports import sweep_table
from dominic_newton.metrics import read_records
from dominic_newton.train_cfg import cfg_from_dict
from dominic_newton.viz.curves import SETTLE_WINDOW, training_summary

TERRAINS = ("eval_box", "boxes", "last_eval_box")


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else list(argv)
    if len(args) != 1 or args[0].startswith("-"):
        print(__doc__)
        return 0 if args and args[0] in ("-h", "--help") else 2
    sweep_dir = Path(args[0])
    try:
        sweep = json.loads((sweep_dir / "sweep.json").read_text())
    except (OSError, ValueError) as e:
        print(f"sweep_report.py: error: SWEEP_DIR: {sweep_dir} has no readable sweep.json ({e})", file=sys.stderr)
        return 2
    evaluations = {}
    for member in sweep["members"]:
        run_dir = sweep_dir / member["name"]
        found = {t: run_dir / f"eval_{t}.json" for t in TERRAINS}
        evaluations[member["name"]] = {t: json.loads(p.read_text()) for t, p in found.items() if p.is_file()}
        records = read_records(run_dir)
        if records and (run_dir / "config.yaml").is_file():
            try:  # a field the config lacks takes its default
                cfg = cfg_from_dict(yaml.safe_load((run_dir / "config.yaml").read_text()))
            except ValueError as e:
                print(f"sweep_report.py: error: {run_dir / 'config.yaml'}: {e}", file=sys.stderr)
                return 2
            window = ((member.get("result") or {}).get("settling") or {}).get("records", SETTLE_WINDOW)
            member["result"] = training_summary(
                records, cfg.dominic.alpha, window, feasible_window=cfg.schedule.feasible_window
            )
    print(sweep_table(sweep, evaluations))
    return 0


if __name__ == "__main__":
    sys.exit(main())

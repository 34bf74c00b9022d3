"""examples/sweep.py: members that differ in what a sweep varies train from one shared checkpoint as one population,
sweep.json summarises them, the same command resumes, and bad input is one line naming the flag (CPU, real sim)."""

from __future__ import annotations

import gzip
import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from dominic_newton.metrics import best_feasible_iterate

TIMING = ("env_steps_per_s", "collection_s", "learn_s", "elapsed_s")


def records(run_dir: Path) -> list[dict]:
    recs = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    return [{k: v for k, v in r.items() if k not in TIMING} for r in recs]


def test_a_sweep_trains_its_members_from_one_expert_and_summarises_them(smoke_run, run_main, tmp_path):
    out = tmp_path / "sweep"
    args = (
        "--from", str(smoke_run / "checkpoints" / "expert.pt"), "--out", str(out), "--member-worlds", "2",
        "--device", "cpu", "--diversity-iterations", "3", "--ppo.update-precision", "bfloat16",
        "--schedule.keep-checkpoints", "1",
        "--member", "base",
        "--member", "pid", "--dominic.lagrange-update", "pid", "--dominic.pid-kp", "3",
        "--member", "seed1", "--seed", "1",
    )  # fmt: skip
    res = run_main("sweep", *args)
    assert res.returncode == 0, res.stderr[-2000:]
    assert "3 members x 2 worlds" in res.stdout and "done" in res.stdout

    summary = json.loads((out / "sweep.json").read_text())
    assert [m["name"] for m in summary["members"]] == ["base", "pid", "seed1"]
    assert summary["members"][1]["flags"] == ["--dominic.lagrange-update", "pid", "--dominic.pid-kp", "3"]
    assert summary["member_worlds"] == 2 and summary["env_steps_per_s"] > 0
    assert summary["shared_flags"] == ["--ppo.update-precision", "bfloat16", "--schedule.keep-checkpoints", "1"]
    for name in ("base", "pid", "seed1"):  # the flags before the first --member are every member's
        cfg = yaml.safe_load((out / name / "config.yaml").read_text())
        assert cfg["ppo"]["update_precision"] == "bfloat16" and cfg["schedule"]["keep_checkpoints"] == 1
    for member in summary["members"]:
        result = member["result"]
        assert result["iteration"] == records(out / member["name"])[-1]["iteration"]
        settling = result["settling"]
        assert settling["records"] == 3 and len(settling["met_share"]) == 2 and len(settling["worst_swing"]) == 3
        # a skill that meets all three meets each: no group's lowest share is below the lowest all-three share
        assert len(settling["group_met_share"]) == 3 and min(settling["group_met_share"]) >= min(settling["met_share"])

    base, pid = records(out / "base"), records(out / "pid")
    warm = [r for r in base if r["phase"] == "warm_start"]
    assert warm and warm == [r for r in pid if r["phase"] == "warm_start"]  # one start, one seed: the same warm start
    div_base = [r["sigma_mu_per_skill"] for r in base if r["phase"] == "diversity"]
    div_pid = [r["sigma_mu_per_skill"] for r in pid if r["phase"] == "diversity"]
    assert len(div_base) == len(div_pid) == 3 and div_base != div_pid  # the multiplier update is the member's own
    assert (out / "pid" / "config.yaml").read_text().count("lagrange_update: pid") == 1
    seed1 = records(out / "seed1")
    assert [r["losses"] for r in seed1] != [r["losses"] for r in base]  # its own action noise and minibatches

    again = run_main("sweep", *args)  # all done: the same command trains nothing more
    assert again.returncode == 0 and records(out / "base") == base


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (("--member", "a", "--env.num-envs", "8"), "--member a: got --env.num-envs 8, allowed: --seed"),
        (("--member", "a", "--dominic.l0", "-1"), "--member a: --dominic.l0"),
        (
            ("--member", "a", "--dominic.l0", "3", "--device", "cpu"),
            "--member a: got --device cpu, allowed: --seed, --dominic.alpha, --dominic.l0, --dominic.intrinsic, ",
        ),
        (("--member", "a", "--device", "cpu"), "give the sweep's own --device before the first --member)"),
        (("--member", "a", "--env.sigma-torque", "200"), "got --env.sigma-torque 200, allowed: --seed, "),
        (("--member", "a b"), "--member: got 'a b', allowed: a name of"),
        (("--member", "a", "--member", "a"), "--member: got the names ['a', 'a'], allowed: distinct names"),
        (("--member-worlds", "0", "--member", "a"), "--member-worlds: got 0, allowed: an integer >= 1"),
        (
            ("--env.num-envs", "8", "--member", "a"),
            "got --env.num-envs before the first --member, allowed: the sweep's own --member-worlds",
        ),
        (("--ppo.update-precision", "fp8", "--member", "a"), "the members' shared flags: "),
        (("--member", "a"), "--diversity-iterations: the schedule ends at iteration"),
    ],
)
def test_bad_sweeps_are_refused_in_one_line_naming_the_flag(smoke_run, run_main, tmp_path, extra, message):
    """The smoke run's compact.pt stands at the end of its schedule: a sweep from it must be told to go on."""
    res = run_main("sweep", "--from", str(smoke_run / "checkpoints" / "compact.pt"), "--out", str(tmp_path), *extra)
    assert res.returncode == 2, res.stdout[-2000:] + res.stderr[-2000:]
    line = res.stderr.strip()
    assert "\n" not in line and line.startswith("sweep.py: error: ") and message in line, line


def test_the_report_of_the_committed_sweep_reads_its_evaluations_and_summary(run_main, tmp_path):
    """sweep_report.py on docs/runs/2026-12-21_sweep: one row per member, in sweep.json's order; each cell what a
    reader would count in the member's eval.json files (success over all episodes and of the worst skill, skills
    passing the box left or right in most episodes) and sweep.json's summary; a folder without sweep.json is one
    line."""
    sweep_dir = Path(__file__).resolve().parents[1] / "docs" / "runs" / "2026-12-21_sweep"
    sweep = json.loads((sweep_dir / "sweep.json").read_text())
    res = run_main("sweep_report", str(sweep_dir))
    assert res.returncode == 0, res.stderr
    rows = [line.split(" | ") for line in res.stdout.splitlines()[2:]]
    assert [r[0].strip("| `") for r in rows] == [m["name"] for m in sweep["members"]] and len(rows) == 5
    for row, member in zip(rows, sweep["members"], strict=True):
        box = json.loads((sweep_dir / member["name"] / "eval_eval_box.json").read_text())
        tiles = json.loads((sweep_dir / member["name"] / "eval_boxes.json").read_text())
        reached = [[e["outcome"] == "reached" for e in s["episodes"]] for s in box["skills"]]
        worst = min(sum(r) / len(r) for r in reached)
        assert row[2] == f"{100 * sum(map(sum, reached)) / 128:.0f} % ({100 * worst:.0f} %)"
        sides = [max(("left", "right", "over", "none"), key=s["sides"].get) for s in box["skills"]]
        assert row[3] == f"{sides.count('left')} / {sides.count('right')}"
        on_tiles = [e["outcome"] == "reached" for s in tiles["skills"] for e in s["episodes"]]
        assert row[5] == f"{100 * sum(on_tiles) / len(on_tiles):.0f} %"
        assert row[6] == "-"  # no evaluation of the last iterate beside the output's
        met = member["result"]["settling"]["met_share"]
        assert row[10] == f"{100 * min(met):.0f} % / {100 * max(met):.0f} % of 300"
        # each group's lowest share of a skill meeting it, counted from the member's archived records
        alpha = yaml.safe_load((sweep_dir / member["name"] / "config.yaml").read_text())["dominic"]["alpha"]
        recs = [json.loads(line) for line in gzip.open(sweep_dir / member["name"] / "metrics.jsonl.gz", "rt")]
        last = [r for r in recs if r["phase"] == "diversity"][-300:]
        groups = ("task", "regularizer", "style")
        shares = [
            min(np.mean([r["vbar_per_skill"][g][z] >= a * r["v_star"][g] for r in last]) for z in range(8))
            for g, a in zip(groups, alpha, strict=True)
        ]
        assert row[11] == " / ".join(f"{100 * x:.0f} %" for x in shares)
        # the member's best feasible iterate, from its records (the rule's own tests: test_feasible_iterate.py)
        best = best_feasible_iterate(recs, tuple(alpha), 10)
        assert row[9] == f"{best['iteration'] + 1} ({best['diversity']:.2f})"
    rep = rows[0]  # the base's own configuration: one skill left of the box in all 16 episodes, one right in 10
    assert rep[3] == "1 / 1" and rep[1] == "(the start's configuration)"
    bad = run_main("sweep_report", str(tmp_path))
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "sweep.json" in bad.stderr

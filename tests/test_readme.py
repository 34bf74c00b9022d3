"""The README as a newcomer runs it: its main command, then every follow-up command that names the run it wrote
(``runs/latest``), on a smoke run; and its cpu-preset figures against the committed run (docs/runs/)."""

from __future__ import annotations

import gzip
import json
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from example_scripts import example

from dominic_newton.metrics import meets_every_bound

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
CPU_RUN = ROOT / "docs" / "runs" / "2026-12-24_cpu"

SMOKE = ("--preset", "smoke", "--schedule.save-interval", "1", "--schedule.keep-checkpoints", "1")
"""What the test adds to the main command: seconds instead of minutes, and a checkpoint every iteration."""
FAST = {
    "play_skills.py": ("--steps", "2", "--no-robot"),
    "sim2sim.py": ("--steps", "2", "--seeds", "1"),
    "export_skills.py": ("--check-samples", "8"),
}
"""What the test adds to a follow-up command of a script: a few steps of each episode."""
ARGS = {
    "play_skills.py": "PlayArgs",
    "plot_run.py": "PlotArgs",
    "export_skills.py": "ExportArgs",
    "sim2sim.py": "Sim2SimArgs",
}


def readme_commands() -> list[str]:
    """Every command line of the README's bash blocks (continuations joined, comments dropped)."""
    out = []
    for block in re.findall(r"```bash\n(.*?)```", README, flags=re.S):
        for line in block.replace("\\\n", " ").splitlines():
            line = line.split("  #")[0].strip()
            if line:
                out.append(line)
    return out


def follow_ups() -> list[str]:
    """The commands that name the main command's run, but for the viewers' (they wait for a person) and torchrun's."""
    return [
        c
        for c in readme_commands()
        if "runs/latest" in c and not c.startswith("torchrun") and not re.search(r"--(spawn|web)\b", c)
    ]


@pytest.fixture(scope="module")
def newcomer(tmp_path_factory):
    """A fresh directory in which the README's main command has run (with ``SMOKE``): ``(cwd, stdout)``."""
    cwd = tmp_path_factory.mktemp("newcomer")
    main = next(c for c in readme_commands() if c == "python examples/train_solo.py")
    argv = shlex.split(main)[1:]
    res = subprocess.run(
        [sys.executable, str(ROOT / argv[0]), *argv[1:], *SMOKE], cwd=cwd, capture_output=True, text=True
    )
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    return cwd, res.stdout


def test_the_main_command_names_its_run_as_runs_latest_and_keeps_the_checkpoints_it_should(newcomer):
    import yaml

    cwd, out = newcomer
    latest = cwd / "runs" / "latest"
    assert latest.is_symlink() and re.fullmatch(r"\d{8}-\d{6}", os.readlink(latest))
    run_dir = f"runs/{os.readlink(latest)}"
    saved = yaml.safe_load((latest / "config.yaml").read_text())
    assert (saved["run_dir"], saved["device"], saved["preset"]) == (run_dir, "cpu", "smoke")
    assert f"run dir {run_dir} (also runs/latest)" in out
    assert f"python examples/play_skills.py {run_dir}" in out
    # every iteration saved; the phase ends (2: expert, 3: warm start, 5: the end) and the newest other one kept
    models = sorted(p.name for p in (latest / "checkpoints").glob("model_*.pt"))
    assert models == ["model_000002.pt", "model_000003.pt", "model_000004.pt", "model_000005.pt"]


@pytest.mark.parametrize("command", follow_ups())
def test_every_readme_follow_up_command_works_after_the_main_command(newcomer, command, monkeypatch, capsys):
    import tyro

    cwd, _ = newcomer
    monkeypatch.chdir(cwd)
    argv = shlex.split(command)
    script = Path(argv[1]).name
    module = example(script.removesuffix(".py"))
    args = [*argv[2:], *FAST.get(script, ())]
    if script == "train_solo.py":
        assert module.main(args) == 0
        assert "train_solo.py: done" in capsys.readouterr().out
    else:
        assert module.main(tyro.cli(getattr(module, ARGS[script]), args=args)) is not None


def test_the_follow_up_commands_cover_what_a_newcomer_runs_next():
    scripts = {Path(shlex.split(c)[1]).name for c in follow_ups()}
    assert scripts >= {"train_solo.py", "play_skills.py", "plot_run.py", "export_skills.py", "sim2sim.py"}
    assert not any("runs/cpu" in c and "--run-dir runs/cpu" not in c for c in readme_commands())


def _cpu_run(run: Path = CPU_RUN, evals: str = "{}_16seeds") -> tuple[list[dict], dict, dict]:
    """A committed cpu-preset run's metrics and its evaluations at the box and on tiles (``evals``: their file stem)."""
    with gzip.open(run / "metrics.jsonl.gz", "rt") as f:
        records = [json.loads(line) for line in f]
    box, tiles = (json.loads((run / f"eval_{evals.format(name)}.json").read_text()) for name in ("box", "tiles"))
    return records, box, tiles


def _mean(records: list[dict], key: str) -> float:
    xs = [r[key] for r in records if r[key] is not None]
    return sum(xs) / len(xs)


def _reached(report: dict) -> tuple[int, int]:
    episodes = [e for s in report["skills"] for e in s["episodes"]]
    return sum(e["outcome"] == "reached" for e in episodes), len(episodes)


def _reached_pct(report: dict) -> int:
    """The share of the evaluation's episodes that reached the target, in whole percent."""
    reached, episodes = _reached(report)
    return round(100 * reached / episodes)


def test_the_readmes_cpu_preset_figures_are_the_committed_run():
    """README's "On a laptop" paragraph against docs/runs/2026-12-24_cpu: the training success over the last 50
    iterations and over the warm start (means over the iterations in which episodes ended), the diversity of psi over
    the same spans, the episodes that reached the target in the committed evaluations (16 seeds a skill) and the
    diversity iterations in which every skill met every bound."""
    text = " ".join(README.split())
    m = re.search(
        r"they reach the target in (\d+) % of their training episodes \(the expert's warm start: (\d+) %\), at a "
        r"diversity of psi of ([\d.]+) against the warm start's ([\d.]+)\. Evaluated with 16 seeds a skill, they "
        r"reach it in (\d+) % of the episodes at the evaluation box \((\d+) of (\d+), against 98 % for the shipped "
        r"expert\) and in (\d+) % on random box tiles\. .*?every skill met every bound in (\d+) of the (\d+) diversity "
        r"iterations",
        text,
    )
    assert m, "the README's cpu-preset sentence changed: update this test's pattern with it"
    records, box, tiles = _cpu_run()
    warm = [r for r in records if r["phase"] == "warm_start"]
    diversity = [r for r in records if r["phase"] == "diversity"]
    last = diversity[-50:]
    assert int(m[1]) == round(100 * _mean(last, "success_rate"))
    assert int(m[2]) == round(100 * _mean(warm, "success_rate"))
    assert float(m[3]) == round(_mean(last, "diversity"), 2)
    assert float(m[4]) == round(_mean(warm, "diversity"), 2)
    assert (int(m[6]), int(m[7])) == _reached(box) and int(m[5]) == _reached_pct(box)
    assert int(m[8]) == _reached_pct(tiles)
    assert box["seeds"] == tiles["seeds"] == 16 and box["terrain"] == "eval_box" and tiles["terrain"] == "boxes"
    alpha = tuple(yaml.safe_load((CPU_RUN / "config.yaml").read_text())["dominic"]["alpha"])
    assert (int(m[9]), int(m[10])) == (sum(meets_every_bound(r, alpha) for r in diversity), len(diversity))

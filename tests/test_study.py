"""The user-visible commands: ``examples/study.py --preset smoke`` and ``examples/plot_study.py`` end to end (CPU)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run(script: str, *args: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, str(ROOT / "examples" / script), *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=ROOT)


def test_study_runs_a_smoke_panel_resumes_and_plots(smoke_run, tmp_path):
    out = tmp_path / "study"
    args = ["--expert", str(smoke_run / "checkpoints" / "expert.pt"), "--out", str(out)]
    args += ["--panel", "alpha_t", "--l0", "1", "2", "--preset", "smoke", "--device", "cpu", "--population-size", "4"]
    proc = run("study.py", *args)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    study = json.loads((out / "study.json").read_text())
    assert len(study["members"]) == 6  # 3 alphas x 2 l0, run as populations of 4 and 2
    assert "6 members from" not in proc.stdout and "4 members from" in proc.stdout and "2 members from" in proc.stdout
    lines = {}
    for m in study["members"]:
        run_dir = out / m["name"]
        assert (run_dir / "config.yaml").is_file() and (run_dir / "checkpoints" / "compact.pt").is_file()
        lines[m["name"]] = (run_dir / "metrics.jsonl").read_text()
        assert m["result"]["diversity"] is not None and m["result"]["return_percent"]["task"] is not None
        assert m["panels"] == {"alpha_t": 0}
    assert len({m["result"]["diversity"] for m in study["members"]}) > 1  # members are distinct runs

    again = run("study.py", *args)  # every member done: nothing reruns, nothing is appended
    assert again.returncode == 0, again.stderr[-3000:]
    assert "members from" not in again.stdout
    assert {m: (out / m / "metrics.jsonl").read_text() for m in lines} == lines

    plot = run("plot_study.py", str(out))
    assert plot.returncode == 0, plot.stderr[-3000:]
    assert (out / "study.png").stat().st_size > 10_000
    assert "alpha_0.9_0.7_0.9_l0_2" in plot.stdout and "diversity" in plot.stdout


def test_study_rejects_a_bad_l0_in_one_line(smoke_run, tmp_path):
    proc = run(
        "study.py", "--expert", str(smoke_run / "checkpoints" / "expert.pt"), "--out", str(tmp_path), "--l0", "0"
    )
    assert proc.returncode == 2 and proc.stderr.strip().count("\n") == 0 and "--l0" in proc.stderr

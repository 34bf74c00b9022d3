"""The constraint loop's measurement (``viz.curves.constraint_loop``, ``examples/constraint_loop.py``) on records
made with a known noise, a known correlation of that noise and a known delay between the multiplier and the ratio:
what the loop's tuning rests on must read those back."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import yaml

from dominic_newton.viz.curves import constraint_loop

ROOT = Path(__file__).resolve().parents[1]
GROUPS = ("task", "regularizer", "style")
ALPHA = (0.9, 0.8, 0.7)
V_STAR = {"task": 20.0, "regularizer": 30.0, "style": 60.0}


def loop_records(*, iterations=1200, skills=4, noise=0.02, phi=0.5, delay=15, gain=0.3, seed=0) -> list[dict]:
    """Diversity-phase records whose ratio of each skill and group is 1 + gain * sigma(t - delay) + AR(1) noise
    (coefficient phi, stationary standard deviation ``noise``), sigma a slow random walk in [0.05, 0.95]."""
    rng = np.random.default_rng(seed)
    m = len(GROUPS)
    sigma = np.clip(0.5 + np.cumsum(rng.normal(0, 0.01, (iterations, m, skills)), axis=0), 0.05, 0.95)
    eps = np.zeros((iterations, m, skills))
    innovation = noise * np.sqrt(1 - phi**2)
    for t in range(1, iterations):
        eps[t] = phi * eps[t - 1] + rng.normal(0, innovation, (m, skills))
    lagged = np.concatenate([np.repeat(sigma[:1], delay, axis=0), sigma[:-delay]])
    ratio = 1.0 + gain * lagged + eps
    out = []
    for t in range(iterations):
        out.append(
            dict(
                iteration=1000 + t,
                phase="diversity",
                v_star=dict(V_STAR),
                vbar_per_skill={g: list(ratio[t, j] * ALPHA[j] * V_STAR[g]) for j, g in enumerate(GROUPS)},
                sigma_mu_per_skill={g: list(sigma[t, j]) for j, g in enumerate(GROUPS)},
                sigma_mu={g: float(sigma[t, j].mean()) for j, g in enumerate(GROUPS)},
            )
        )
    return out


def test_the_loop_reads_back_the_noise_its_persistence_and_the_response_delay():
    # phi = 0.5: autocorrelation 0.5 at lag 1 and 0.25 at lag 2, so the first lag below 1/e is 2; with phi = 0.9 it
    # is 10, of which the 21-iteration trend's subtraction leaves the fast part: longer than 2 all the same
    loop = constraint_loop(loop_records(phi=0.5), ALPHA, last=600)
    for g in GROUPS:
        assert loop[g]["correlation_time"] == 2
        # the residual about a 21-iteration trend keeps most of an AR(1) noise of short memory
        assert 0.85 * 0.02 < loop[g]["noise"] < 1.1 * 0.02, loop[g]["noise"]
        assert abs(loop[g]["response_lag"] - 15) <= 3, loop[g]["response_lag"]
    slow = constraint_loop(loop_records(phi=0.9, delay=30), ALPHA, last=600)
    assert all(slow[g]["correlation_time"] > 2 for g in GROUPS), slow
    assert all(abs(slow[g]["response_lag"] - 30) <= 3 for g in GROUPS)
    # the noise scales with the records' noise
    quiet = constraint_loop(loop_records(noise=0.005), ALPHA, last=600)
    assert all(quiet[g]["noise"] < 0.5 * loop[g]["noise"] for g in GROUPS)


def test_too_short_a_diversity_phase_has_no_loop():
    assert constraint_loop(loop_records(iterations=20), ALPHA) == {g: None for g in GROUPS}


def test_the_script_tables_each_run_and_refuses_a_bad_flag(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in loop_records(iterations=400)))
    (run / "config.yaml").write_text(yaml.safe_dump({"dominic": {"alpha": list(ALPHA)}}))
    script = [sys.executable, str(ROOT / "examples" / "constraint_loop.py")]
    proc = subprocess.run([*script, str(run), "--last", "300"], capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    rows = [line for line in proc.stdout.splitlines() if line.startswith("| run | ") and "| group |" not in line]
    assert len(rows) == 3 and all(f"| {g} |" in proc.stdout for g in GROUPS)
    bad = subprocess.run([*script, str(run), "--last", "5"], capture_output=True, text=True, cwd=ROOT)
    assert bad.returncode == 2 and bad.stderr.strip().count("\n") == 0 and "--last: got 5" in bad.stderr
    # a folder that holds no run beside one that does (a sweep's plots/) is left out with a note; alone, an error
    (tmp_path / "plots").mkdir()
    both = subprocess.run([*script, str(run), str(tmp_path / "plots")], capture_output=True, text=True, cwd=ROOT)
    assert both.returncode == 0 and "plots holds no run" in both.stderr
    assert sum(line.startswith("| run | ") for line in both.stdout.splitlines()) == 1 + 3  # the header, 3 groups
    alone = subprocess.run([*script, str(tmp_path / "plots")], capture_output=True, text=True, cwd=ROOT)
    assert alone.returncode == 2 and alone.stderr.strip().count("\n") == 0 and "RUN: none of" in alone.stderr

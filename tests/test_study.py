"""The user-visible commands: ``examples/study.py --preset smoke`` and ``examples/plot_study.py`` end to end (CPU)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from example_scripts import example

from dominic_newton.checkpoint import Checkpoint

ROOT = Path(__file__).resolve().parents[1]
TIMING = ("env_steps_per_s", "collection_s", "learn_s", "elapsed_s")


def run(script: str, *args: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, str(ROOT / "examples" / script), *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=ROOT)


def study_args(smoke_run: Path, out: Path) -> list[str]:
    """A smoke panel: 3 alphas x 2 l0, as populations of 4 and 2 members."""
    args = ["--from", str(smoke_run / "checkpoints" / "expert.pt"), "--out", str(out)]
    return args + [
        "--panel",
        "alpha_t",
        "--l0",
        "1",
        "2",
        "--preset",
        "smoke",
        "--device",
        "cpu",
        "--population-size",
        "4",
    ]


def member_records(out: Path) -> dict[str, list[dict]]:
    """Each member's metrics.jsonl without the timings."""
    study = json.loads((out / "study.json").read_text())
    recs = {}
    for m in study["members"]:
        lines = (out / m["name"] / "metrics.jsonl").read_text().splitlines()
        recs[m["name"]] = [{k: v for k, v in json.loads(line).items() if k not in TIMING} for line in lines]
    return recs


@pytest.fixture(scope="module")
def study(smoke_run, tmp_path_factory):
    """An uninterrupted smoke study: (its directory, the command's output)."""
    out = tmp_path_factory.mktemp("study") / "study"
    proc = run("study.py", *study_args(smoke_run, out))
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return out, proc


def test_study_runs_a_smoke_panel_resumes_and_plots(smoke_run, study, run_main):
    out, proc = study
    study_json = json.loads((out / "study.json").read_text())
    assert len(study_json["members"]) == 6  # 3 alphas x 2 l0, run as populations of 4 and 2
    assert "6 members from" not in proc.stdout and "4 members from" in proc.stdout and "2 members from" in proc.stdout
    lines = {}
    for m in study_json["members"]:
        run_dir = out / m["name"]
        assert (run_dir / "config.yaml").is_file() and (run_dir / "checkpoints" / "compact.pt").is_file()
        lines[m["name"]] = (run_dir / "metrics.jsonl").read_text()
        assert m["result"]["diversity"] is not None and m["result"]["return_percent"]["task"] is not None
        assert m["panels"] == {"alpha_t": 0}
    assert len({m["result"]["diversity"] for m in study_json["members"]}) > 1  # members are distinct runs
    # the paper's 15-d features from an expert of the 3-d ones: its successor features start afresh, the rest is its
    expert = Checkpoint.open(smoke_run / "checkpoints" / "expert.pt")
    member = Checkpoint.open(out / study_json["members"][0]["name"] / "checkpoints" / "compact.pt")
    assert (expert.cfg.env.features, member.cfg.env.features) == ("velocity_direction", "velocity_joints")
    assert expert.state["alg"]["psi"].shape[-1] == 3 and member.state["alg"]["psi"].shape[-1] == 15
    assert torch.equal(member.state["alg"]["v_star"], expert.state["alg"]["v_star"])

    again = run_main("study", *study_args(smoke_run, out))  # every member done: nothing reruns, nothing is appended
    assert again.returncode == 0, again.stderr[-3000:]
    assert "members from" not in again.stdout
    assert {m: (out / m / "metrics.jsonl").read_text() for m in lines} == lines

    plot = run_main("plot_study", str(out))
    assert plot.returncode == 0, plot.stderr[-3000:]
    assert (out / "study.png").stat().st_size > 10_000
    assert "alpha_0.9_0.7_0.9_l0_2" in plot.stdout and "diversity" in plot.stdout
    check_recording(out / "study.rrd", study_json)


def test_a_members_result_averages_its_last_records(tmp_path):
    """study.json's result of a member: the means over its last RESULT_WINDOW records (all of a shorter run) of the
    diversity, vbar / v* in percent and vbar / (alpha v*), records without v* left out of the percentage."""
    study = example("study")
    window = study.RESULT_WINDOW
    n = window + 50

    def record(i: int) -> dict:
        v_star = None if i == n - 1 else {"task": 200.0, "style": 50.0}
        return dict(iteration=i, diversity=float(i), vbar={"task": float(i), "style": 10.0}, v_star=v_star,
                    constraint={"task": i / 100, "style": 0.5})  # fmt: skip

    path = tmp_path / "metrics.jsonl"
    path.write_text("".join(json.dumps(record(i)) + "\n" for i in range(n)))
    last = range(n - window, n)
    result = study.summary(tmp_path)
    assert (result["iteration"], result["records"]) == (n - 1, window)
    assert result["diversity"] == pytest.approx(sum(last) / window)
    with_v_star = [i for i in last if i != n - 1]
    assert result["return_percent"]["task"] == pytest.approx(100 * sum(with_v_star) / len(with_v_star) / 200)
    assert result["return_percent"]["style"] == pytest.approx(20.0)
    assert result["constraint"]["task"] == pytest.approx(sum(last) / window / 100)
    path.write_text("".join(json.dumps(record(i)) + "\n" for i in range(5)))
    assert study.summary(tmp_path)["records"] == 5 and study.summary(tmp_path)["diversity"] == pytest.approx(2.0)


def check_recording(path: Path, study_json: dict) -> None:
    """study.rrd loads and holds the figure's data: a point per run (labelled with its values), its pie's three
    sectors, the table, a blueprint."""
    from rerun.chunk import RrdReader

    entities: dict[str, list] = {}
    for chunk in RrdReader(path).stream().to_chunks():
        entities.setdefault(chunk.entity_path, []).append(chunk.to_record_batch())

    def column(entity: str, name: str) -> list:
        return [v for rb in entities[entity] if name in rb.schema.names for v in rb.column(name).to_pylist()]

    labels = column("/study/alpha_t/runs", "Points2D:labels")[0]
    assert len(labels) == 6 and len(column("/study/alpha_t/runs", "Points2D:positions")[0]) == 6
    for m in study_json["members"]:
        value = f"diversity {m['result']['diversity']:.3g}, task {m['result']['return_percent']['task']:.1f} %"
        assert f"l0={m['l0']:g}: {value}" in labels
        assert len(column(f"/study/alpha_t/pies/{m['name']}", "LineStrips2D:strips")[0]) == 3
    assert "alpha_0.9_0.7_0.9_l0_2" in column("/study/table", "TextDocument:text")[0][0]
    assert len(RrdReader(path).blueprints()) == 1


def test_study_stopped_with_until_resumes_to_the_uninterrupted_study(smoke_run, study, tmp_path):
    """--until 3 stops both populations after their first iteration from the expert (the warm start); the same
    command without it resumes them from population.pt and ends with exactly the uninterrupted study's records (CPU,
    one torch thread)."""
    out = tmp_path / "study"
    first = run("study.py", *study_args(smoke_run, out), "--until", "3")
    assert first.returncode == 0, first.stdout[-3000:] + first.stderr[-3000:]
    assert "stopped at iteration 3 / 5" in first.stdout
    assert all(len(r) == 1 for r in member_records(out).values())
    second = run("study.py", *study_args(smoke_run, out))
    assert second.returncode == 0, second.stdout[-3000:] + second.stderr[-3000:]
    assert "4 members from iteration 3 / 5" in second.stdout and "a fresh simulation" not in second.stderr
    assert member_records(out) == member_records(study[0])


def test_a_shared_warm_start_of_the_study_features_starts_the_members_diversity_phase(smoke_run, tmp_path, run_main):
    """The warm start trained once (train_solo.py from the 3-d expert with the 15-d features, no diversity phase)
    starts every member at its end: they run the diversity phase alone, with its v*, its 15-d psi, their own alpha."""
    warm = tmp_path / "warm"
    expert = str(smoke_run / "checkpoints" / "expert.pt")
    args = ("--preset", "smoke", "--expert", expert, "--env.features", "velocity_joints", "--run-dir", str(warm))
    proc = run_main("train_solo", *args, "--schedule.diversity-iterations", "0")
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    start = Checkpoint.open(warm / "checkpoints" / "compact.pt")
    assert (start.iteration, start.expert_end) == (3, 2)  # the smoke schedule: 2 expert, 1 warm-start iteration

    out = tmp_path / "study"
    args = ("--from", str(start.path), "--out", str(out), "--panel", "alpha_t", "--l0", "1")
    proc = run_main("study", *args, "--preset", "smoke", "--device", "cpu")
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "3 members from iteration 3 / 5" in proc.stdout
    mu = {}
    for m in json.loads((out / "study.json").read_text())["members"]:
        records = [json.loads(line) for line in (out / m["name"] / "metrics.jsonl").read_text().splitlines()]
        assert [(r["iteration"], r["phase"]) for r in records] == [(3, "diversity"), (4, "diversity")]
        member = Checkpoint.open(out / m["name"] / "checkpoints" / "compact.pt").state["alg"]
        assert member["psi"].shape[-1] == 15 and torch.equal(member["v_star"], start.state["alg"]["v_star"])
        mu[m["alpha"][0]] = member["mu"][0]  # the task group's multipliers [skills], of the varied alpha_t
    assert not torch.equal(mu[0.5], mu[0.9])


def test_only_an_expert_at_its_end_starts_members_of_other_features(run_main, smoke_run, tmp_path):
    """A checkpoint whose successor features have trained (the smoke run's end) cannot start the 15-d study: one line
    naming the file and both feature maps; with its own features it would."""
    compact = smoke_run / "checkpoints" / "compact.pt"
    args = ("--from", str(compact), "--out", str(tmp_path / "s"), "--panel", "alpha_t", "--l0", "1")
    proc = run_main("study", *args, "--preset", "smoke", "--device", "cpu", "--until", "1")
    assert proc.returncode == 2 and proc.stderr.strip().count("\n") == 0, proc.stderr[-2000:]
    assert str(compact) in proc.stderr and "'velocity_direction', this run 'velocity_joints'" in proc.stderr


def test_a_start_past_its_warm_start_is_refused_in_one_line(run_main, smoke_run, tmp_path):
    """The smoke run's end (its diversity phase trained) with its own features: the members would not start their
    diversity phase where a warm start ends."""
    compact = smoke_run / "checkpoints" / "compact.pt"
    args = ("--from", str(compact), "--out", str(tmp_path / "s"), "--features", "velocity_direction")
    proc = run_main("study", *args, "--preset", "smoke", "--device", "cpu")
    assert proc.returncode == 2 and proc.stderr.strip().count("\n") == 0, proc.stderr[-2000:]
    assert "--from" in proc.stderr and "past the end of its warm start (3)" in proc.stderr


def test_study_rejects_a_bad_l0_in_one_line(run_main, smoke_run, tmp_path):
    proc = run_main(
        "study", "--from", str(smoke_run / "checkpoints" / "expert.pt"), "--out", str(tmp_path), "--l0", "0"
    )
    assert proc.returncode == 2 and proc.stderr.strip().count("\n") == 0 and "--l0" in proc.stderr

"""The run's output is its best feasible iterate: an iterate of the diversity phase is feasible when every skill met
every group's bound vbar >= alpha v* in each of the last ``feasible_window`` iterations, and checkpoints/
best_feasible.pt keeps the feasible iterate of the largest diversity. The rule on hand-made metrics files (and a
NumPy reference of it), its state through a checkpoint, the closing summary's line, which checkpoint the tools take
from a run directory, and one real training run on Warp's CPU device that writes best_feasible.pt as it goes."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from dominic_newton.checkpoint import BEST_FEASIBLE, Checkpoint, run_output
from dominic_newton.metrics import (
    FeasibleIterate,
    best_feasible_iterate,
    meets_every_bound,
    read_records,
    run_summary,
)

GROUPS = ("task", "regularizer", "style")
ALPHA = (0.9, 0.8, 0.7)
V_STAR = {"task": 1.0, "regularizer": 2.0, "style": 0.5}
MET = {g: [1.1 * v] * 2 for g, v in V_STAR.items()}  # two skills, each 10 % above v* (so above alpha v*)


def rec(iteration: int, phase: str = "diversity", diversity: float | None = 0.5, vbar: dict | None = None, **kw):
    """A metrics.jsonl record with the fields the rule and the summary read; two skills that meet every bound
    unless ``vbar`` says otherwise."""
    return {
        "iteration": iteration,
        "phase": phase,
        "episodes": 4,
        "success_rate": 0.5,
        "final_distance": 1.0,
        "diversity": None if phase == "expert" else diversity,
        "v_star": None if phase == "expert" else dict(V_STAR),
        "vbar_per_skill": {g: list(v) for g, v in (MET if vbar is None else vbar).items()},
        **kw,
    }


def below(group: str, skill: int) -> dict:
    """The vbar of ``MET`` with one skill of one group just under its bound alpha^j v*_j."""
    j = GROUPS.index(group)
    vbar = {g: list(v) for g, v in MET.items()}
    vbar[group][skill] = 0.99 * ALPHA[j] * V_STAR[group]
    return vbar


def through_file(tmp_path: Path, records: list[dict]) -> list[dict]:
    """The records as a run leaves them: one JSON line each in metrics.jsonl, read back by ``read_records``."""
    (tmp_path / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    back = read_records(tmp_path)
    assert back == records
    return back


# -- the rule on hand-made records ----------------------------------------------------------------------------------


def test_a_streak_shorter_than_the_window_gives_no_feasible_iterate(tmp_path):
    recs = through_file(tmp_path, [rec(0, "expert"), rec(1, "warm_start")] + [rec(i) for i in range(2, 6)])
    assert best_feasible_iterate(recs, ALPHA, window=5) is None  # 4 diversity iterates meeting the bounds
    assert best_feasible_iterate(recs, ALPHA, window=4) is not None


def test_a_streak_of_exactly_the_window_makes_its_last_iterate_feasible(tmp_path):
    """Window 3: of three iterates in a row meeting every bound, the third is the first feasible one."""
    recs = through_file(tmp_path, [rec(0, "warm_start", diversity=0.1)] + [rec(1 + k, diversity=0.2) for k in range(3)])
    best = best_feasible_iterate(recs, ALPHA, window=3)
    assert best == dict(iteration=3, diversity=0.2, feasible=1, largest_diversity=0.2)


def test_the_most_diverse_feasible_iterate_wins_not_a_more_diverse_infeasible_one(tmp_path):
    """The last iterate is the run's most diverse, but one skill misses the task bound there: the best feasible
    iterate is the most diverse of the feasible ones, and ``largest_diversity`` reports the infeasible one."""
    diversities = [0.3, 0.9, 0.6, 0.7]
    recs = [rec(i, diversity=d) for i, d in enumerate(diversities)]
    recs.append(rec(4, diversity=2.5, vbar=below("task", 1)))
    recs.append(rec(5, diversity=0.8))  # the streak restarts: not feasible for a window of 2
    best = best_feasible_iterate(through_file(tmp_path, recs), ALPHA, window=2)
    assert best == dict(iteration=1, diversity=0.9, feasible=3, largest_diversity=2.5)
    # with window 1 the last iterate is feasible too, but less diverse than iteration 1
    assert best_feasible_iterate(recs, ALPHA, window=1)["iteration"] == 1
    # a tie keeps the earlier iterate: best_feasible.pt is not rewritten for no gain
    recs[3] = rec(3, diversity=0.9)
    assert best_feasible_iterate(recs, ALPHA, window=2)["iteration"] == 1
    rule = FeasibleIterate(2)
    assert [rule.update(r, ALPHA) for r in recs] == [False, True, False, False, False, False]


@pytest.mark.parametrize("group", GROUPS)
def test_one_skill_below_its_bound_in_one_group_restarts_the_count(tmp_path, group):
    """Window 3, iterates 0-6, iterate 2 with one skill of ``group`` under its bound: 0 and 1 count 1, 2, then 2
    breaks the streak, and 3, 4, 5 count 1, 2, 3 again: the first feasible iterate is 5, not 2 or 3 or 4."""
    recs = [rec(i, diversity=1.0 + i) for i in range(7)]
    recs[2] = rec(2, diversity=100.0, vbar=below(group, 0))
    recs = through_file(tmp_path, recs)
    assert [meets_every_bound(r, ALPHA) for r in recs] == [True, True, False, True, True, True, True]
    best = best_feasible_iterate(recs, ALPHA, window=3)
    assert (best["iteration"], best["diversity"], best["feasible"]) == (6, 7.0, 2)  # iterates 5 and 6
    assert best["largest_diversity"] == 100.0
    rule = FeasibleIterate(3)
    assert [rule.update(r, ALPHA) for r in recs] == [False, False, False, False, False, True, True]
    assert rule.streak == 4


def test_a_skill_exactly_at_its_bound_meets_it():
    vbar = {g: [ALPHA[j] * V_STAR[g]] * 2 for j, g in enumerate(GROUPS)}
    assert meets_every_bound(rec(0, vbar=vbar), ALPHA)
    assert not meets_every_bound(rec(0, vbar=below("style", 1)), ALPHA)


def test_warm_start_records_never_count(tmp_path):
    """The warm start's iterates meet every bound and are the run's most diverse, but are no output; they do not
    start the diversity phase's streak either."""
    recs = [rec(0, "expert"), rec(1, "expert")]
    recs += [rec(i, "warm_start", diversity=10.0) for i in range(2, 5)]
    recs += [rec(5, diversity=0.4), rec(6, diversity=0.5)]
    recs = through_file(tmp_path, recs)
    assert all(meets_every_bound(r, ALPHA) for r in recs[2:5])
    best = best_feasible_iterate(recs, ALPHA, window=2)
    assert best == dict(iteration=6, diversity=0.5, feasible=1, largest_diversity=0.5)
    assert best_feasible_iterate(recs, ALPHA, window=3) is None  # the warm start's 3 do not make up the streak
    assert best_feasible_iterate(recs[:5], ALPHA, window=1) is None  # no diversity phase: no output
    # a record of another phase inside the window breaks the streak too (the rule takes any sequence of records)
    mixed = [rec(0), rec(1), rec(2, "warm_start"), rec(3), rec(4)]
    assert best_feasible_iterate(mixed, ALPHA, window=3) is None
    assert best_feasible_iterate(mixed, ALPHA, window=2)["feasible"] == 2  # iterates 1 and 4


def test_a_record_with_a_missing_vbar_or_v_star_is_not_feasible(tmp_path):
    none_vbar = {g: list(v) for g, v in MET.items()}
    none_vbar["regularizer"][1] = None  # a non-finite moving average, as metrics_record writes it
    recs = [rec(0, diversity=0.5), rec(1, diversity=3.0, vbar=none_vbar), rec(2, diversity=0.7)]
    recs = through_file(tmp_path, recs)
    assert not meets_every_bound(recs[1], ALPHA)
    assert meets_every_bound(recs[0], ALPHA) and meets_every_bound(recs[2], ALPHA)
    best = best_feasible_iterate(recs, ALPHA, window=1)
    assert (best["iteration"], best["diversity"], best["feasible"]) == (2, 0.7, 2)
    assert best_feasible_iterate(recs, ALPHA, window=2) is None  # iterate 1 breaks the streak of 0 and 2
    assert not meets_every_bound(dict(recs[0], v_star=None), ALPHA)
    assert not meets_every_bound(dict(recs[0], vbar_per_skill=None), ALPHA)


def reference_best(records: list[dict], alpha: tuple[float, ...], window: int) -> tuple[int | None, int]:
    """The rule in NumPy, from its definition: iterate t is feasible when each of the records t-K+1..t is of the
    diversity phase and has every skill's vbar >= alpha v*; the best is the feasible one of the largest diversity
    (the first such on a tie). Returns (the best's iteration or None, how many iterates are feasible)."""
    div = np.array([r["phase"] == "diversity" for r in records])
    vbar = np.array([[r["vbar_per_skill"][g] for g in GROUPS] for r in records], dtype=float)  # [T, m, n]
    target = np.array([[alpha[j] * r["v_star"][g] for j, g in enumerate(GROUPS)] for r in records])  # [T, m]
    met = div & np.all(vbar >= target[:, :, None], axis=(1, 2))
    feasible = np.array([t >= window - 1 and met[t - window + 1 : t + 1].all() for t in range(len(records))])
    if not feasible.any():
        return None, 0
    diversity = np.array([r["diversity"] for r in records], dtype=float)
    return int(np.flatnonzero(feasible)[np.argmax(diversity[feasible])]), int(feasible.sum())


def check_against_reference(records: list[dict], window: int) -> int | None:
    want, count = reference_best(records, ALPHA, window)
    best = best_feasible_iterate(records, ALPHA, window)
    if want is None:
        assert best is None
        return None
    assert best is not None, (window, want)
    assert (best["iteration"], best["diversity"], best["feasible"]) == (want, records[want]["diversity"], count)
    assert best["largest_diversity"] == max(r["diversity"] for r in records if r["phase"] == "diversity")
    return want


@pytest.mark.parametrize("seed", [0, 1, 3])
def test_the_rule_matches_a_numpy_reference_on_a_random_series(tmp_path, seed):
    """300 iterations (a warm start, then the diversity phase) of 3 skills whose moving averages wander around the
    bounds, so that the streaks start and break often; for windows 1 to 6 the chosen iteration, its diversity and
    the count of feasible iterates agree with the reference computed here from the definition."""
    rng = np.random.default_rng(seed)
    v_star = {"task": 1.0, "regularizer": 0.6, "style": -0.4}  # a negative v*: alpha v* lies above it
    target = np.array([ALPHA[j] * v_star[g] for j, g in enumerate(GROUPS)])
    recs = []
    for t in range(300):
        # mostly above the bound, one skill now and then below it
        vbar = target[:, None] + np.abs(target)[:, None] * rng.normal(0.4, 0.2, size=(3, 3))
        recs.append(
            {
                "iteration": t,
                "phase": "warm_start" if t < 20 else "diversity",
                "diversity": float(rng.uniform(0, 2)),
                "v_star": dict(v_star),
                "vbar_per_skill": {g: vbar[j].tolist() for j, g in enumerate(GROUPS)},
                "success_rate": float(rng.uniform()),
            }
        )
    recs = through_file(tmp_path, recs)
    assert 0.5 < np.mean([meets_every_bound(r, ALPHA) for r in recs]) < 0.95  # streaks do break
    chosen = [check_against_reference(recs, window) for window in range(1, 7)]
    assert chosen[0] is not None and chosen[2] is not None
    assert len(set(chosen)) > 1  # the window matters on this series


def test_the_rule_matches_the_reference_for_a_long_streak(tmp_path):
    """Window 10 (the default) on a series that meets the bounds most of the time: a skill misses one in 5 % of
    the iterations."""
    rng = np.random.default_rng(7)
    recs = []
    for t in range(400):
        vbar = {g: [1.1 * V_STAR[g]] * 2 for g in GROUPS}
        if rng.uniform() < 0.05:
            vbar[GROUPS[rng.integers(3)]][rng.integers(2)] = 0.0  # under every (positive) bound
        recs.append(rec(t, "warm_start" if t < 5 else "diversity", diversity=float(rng.uniform(0, 2)), vbar=vbar))
    recs = through_file(tmp_path, recs)
    assert check_against_reference(recs, 10) is not None


# -- its state through a checkpoint ---------------------------------------------------------------------------------


@pytest.mark.parametrize("cut", [3, 4, 12])
def test_the_rule_resumed_from_its_state_goes_on_as_the_uninterrupted_one(cut):
    """A resumed run rebuilds the rule from the checkpoint's ``state()``: the streak in progress and the best so far
    carry over, so the remaining records give the same answers and end in the same best."""
    diversities = [0.1, 0.2, 0.9, 0.3, 0.4, 0.5, 0.95, 0.6, 1.2, 0.7, 0.8, 1.1, 0.9, 1.0]
    recs = [rec(0, "warm_start")] + [rec(i + 1, diversity=d) for i, d in enumerate(diversities)]
    recs[5] = rec(5, diversity=diversities[4], vbar=below("regularizer", 1))
    recs[10] = rec(10, diversity=diversities[9], vbar=below("task", 0))
    whole = FeasibleIterate(3)
    answers = [whole.update(r, ALPHA) for r in recs]
    assert any(answers) and not all(answers)

    first = FeasibleIterate(3)
    for r in recs[:cut]:
        first.update(r, ALPHA)
    state = json.loads(json.dumps(first.state()))  # plain values, as a checkpoint holds them
    assert set(state) == {"streak", "best_iteration", "best_diversity"}
    resumed = FeasibleIterate(3, **state)
    assert [resumed.update(r, ALPHA) for r in recs[cut:]] == answers[cut:]
    assert resumed.state() == whole.state()
    # a fresh rule (what a resume without the state would do) loses the streak or the best
    fresh = FeasibleIterate(3)
    fresh_answers = [fresh.update(r, ALPHA) for r in recs[cut:]]
    assert (fresh_answers, fresh.state()) != (answers[cut:], whole.state())


# -- the closing summary --------------------------------------------------------------------------------------------


def test_the_summary_names_the_best_feasible_iterate_or_says_there_was_none():
    recs = [rec(0, "expert"), rec(1, "warm_start", diversity=0.2)]
    recs += [rec(2, diversity=0.5, success_rate=0.25), rec(3, diversity=0.75, success_rate=0.6)]
    recs += [rec(4, diversity=3.0, vbar=below("style", 0))]
    lines = run_summary(recs, alpha=ALPHA, feasible_window=1)
    best = [line for line in lines if "feasible" in line]
    assert len(best) == 1, lines
    # iteration 3 (0-based) is iteration 4 of the run, its diversity 0.75, its success 60 %
    assert "iteration 4," in best[0] and "diversity 0.75" in best[0], best[0]
    assert "largest 3.00" in best[0] and "success 60 %" in best[0] and "2 of the diversity" in best[0], best[0]
    assert "best_feasible.pt" in best[0]

    lines = run_summary(recs, alpha=ALPHA, feasible_window=3)  # iterate 4 breaks the streak at 2
    none = [line for line in lines if "feasible" in line]
    assert len(none) == 1 and none[0].startswith("no feasible iterate"), lines
    assert "3 iterations in a row" in none[0] and "last iterate" in none[0]
    assert not any("best feasible" in line for line in lines)


def test_the_summary_of_a_run_without_a_diversity_phase_has_no_feasible_line():
    lines = run_summary([rec(0, "expert"), rec(1, "warm_start")], alpha=ALPHA, feasible_window=1)
    assert not any("feasible" in line for line in lines), lines


# -- which checkpoint the tools take --------------------------------------------------------------------------------


def test_run_output_takes_the_best_feasible_iterate_unless_last(tmp_path):
    run_dir = tmp_path / "run"
    ckpts = run_dir / "checkpoints"
    ckpts.mkdir(parents=True)
    (ckpts / "latest.pt").touch()  # placeholders: run_output only chooses, it opens nothing
    (ckpts / "compact.pt").touch()
    (ckpts / BEST_FEASIBLE).touch()
    assert BEST_FEASIBLE == "best_feasible.pt"

    path, phrase = run_output(run_dir)
    assert path == ckpts / "best_feasible.pt" and "best feasible" in phrase
    path, phrase = run_output(run_dir, last=True)
    assert path == ckpts / "latest.pt" and "last" in phrase and "feasible" not in phrase
    assert run_output(ckpts)[0] == ckpts / "best_feasible.pt"  # the checkpoints folder itself
    # a checkpoint file is taken as it is, with or without last
    for name in ("compact.pt", "latest.pt", "best_feasible.pt"):
        for last in (False, True):
            assert run_output(ckpts / name, last=last) == (ckpts / name, "the checkpoint given")

    (ckpts / BEST_FEASIBLE).unlink()
    path, phrase = run_output(run_dir)
    assert path == ckpts / "latest.pt"
    assert "last iterate" in phrase and "no feasible" in phrase
    assert run_output(run_dir, last=True)[0] == ckpts / "latest.pt"
    (ckpts / "latest.pt").unlink()
    assert run_output(run_dir)[0] == ckpts / "compact.pt"  # a run carried in compact form
    (ckpts / "compact.pt").unlink()
    with pytest.raises(FileNotFoundError):
        run_output(run_dir)


# -- a real run ---------------------------------------------------------------------------------------------------


def test_a_training_run_saves_its_best_feasible_iterate_as_it_goes(tmp_path):
    """The smoke run with 3 diversity iterations, window 1 and bounds so low that every diversity iterate of this
    seed meets them (about 7 s on 2 cores after Warp's kernel cache, a resume included): best_feasible.pt holds the
    most diverse one, which here is the middle one (not the last, so the file is not simply each iteration's), and
    carries the rule's state."""
    from dominic_newton.presets import smoke_cfg
    from dominic_newton.runner import Runner

    cfg = smoke_cfg()
    cfg.seed = 8  # its skills clear the bounds by >= 0.2 (v* all positive); seeds 1-7 have a skill below one
    cfg.schedule = dataclasses.replace(cfg.schedule, diversity_iterations=3, feasible_window=1)
    cfg.dominic = dataclasses.replace(cfg.dominic, alpha=(0.05, 0.05, 0.05))
    cfg.run_dir = str(tmp_path / "run")
    Runner(cfg, display=False).learn()

    recs = read_records(cfg.run_dir)
    diversity = [r for r in recs if r["phase"] == "diversity"]
    assert len(diversity) == 3
    alpha = cfg.dominic.alpha
    assert all(meets_every_bound(r, alpha) for r in diversity), "the run's premise: every diversity iterate feasible"
    best = best_feasible_iterate(recs, alpha, 1)
    assert best is not None and best["feasible"] == 3
    assert best["diversity"] == max(r["diversity"] for r in diversity)

    ckpts = Path(cfg.run_dir) / "checkpoints"
    path = ckpts / BEST_FEASIBLE
    assert path.is_file() and not list(ckpts.glob("*.tmp"))
    saved = Checkpoint.open(path)
    assert saved.iteration == best["iteration"] + 1
    saved_best = saved.state["feasible"]["best_diversity"]
    assert saved_best == best["diversity"]
    assert saved.state["feasible"]["best_iteration"] == best["iteration"]
    assert "env" not in saved.state  # the compact form
    latest = Checkpoint.open(ckpts / "latest.pt")
    assert latest.iteration == cfg.schedule.total_iterations
    assert latest.state["feasible"] == dict(streak=3, best_iteration=best["iteration"], best_diversity=saved_best)
    assert best["iteration"] != recs[-1]["iteration"]  # seed 8's most diverse iterate is not its last
    assert saved.iteration != latest.iteration

    assert run_output(cfg.run_dir) == (path, "the run's best feasible iterate (--last: its last)")
    # a run resumed from the checkpoint after the first diversity iterate goes on with that iterate's streak and
    # best (a fresh rule would not know that iteration 3 was feasible), and saves the same output
    mid = Checkpoint.open(ckpts / "model_000004.pt")
    first = next(r for r in recs if r["iteration"] == 3)
    assert mid.state["feasible"] == dict(streak=1, best_iteration=3, best_diversity=first["diversity"])
    resumed = Runner(dataclasses.replace(cfg, run_dir=str(tmp_path / "resumed")), display=False)
    resumed.load(mid)
    assert resumed.feasible.state() == mid.state["feasible"] and resumed.feasible.window == 1
    resumed.learn()
    again = Checkpoint.open(tmp_path / "resumed" / "checkpoints" / BEST_FEASIBLE)
    assert (again.iteration, again.state["feasible"]) == (saved.iteration, saved.state["feasible"])
    summary = run_summary(recs, alpha=alpha, feasible_window=1)
    assert any("best feasible iterate" in line and f"iteration {best['iteration'] + 1}," in line for line in summary)
    # resumed in the same directory from that mid checkpoint, the best_feasible.pt written later (iteration 5, past
    # the resumed 4) belongs to iterations the resumed run drops: it is removed and the rule's best restarts
    in_place = Runner(cfg, display=False)
    in_place.load(mid)
    assert not path.is_file()
    assert in_place.feasible.state() == dict(streak=1, best_iteration=None, best_diversity=None)


def test_a_non_finite_v_star_or_diversity_is_never_feasible():
    """A metrics record writes a non-finite v* or diversity as None or NaN: neither makes an iterate feasible, and
    a NaN diversity never becomes the best that later iterates would have to beat."""
    no_v_star = rec(0, v_star={"task": None, "regularizer": 2.0, "style": 0.5})
    assert not meets_every_bound(no_v_star, ALPHA)
    records = [rec(0, diversity=float("nan")), rec(1, diversity=0.5), rec(2, diversity=0.9)]
    best = best_feasible_iterate(records, ALPHA, 1)
    assert (best["iteration"], best["diversity"], best["largest_diversity"]) == (2, 0.9, 0.9)

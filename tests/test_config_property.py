"""Property tests over the configuration space: every invalid TrainCfg / LocalNavEnvCfg / Solo12Cfg / SimCfg is refused
with one line that names the command-line flag (``--env.robot.kp``), every valid one passes, and a few valid env configs
build.

The tables below are the specification of what is allowed, written independently of the validation code: for each
field a strategy of valid values, a strategy of arbitrary values (wrong types, NaN, infinities, out of range) and a
predicate that says whether a value is allowed (given the rest of the config, for the fields that depend on others).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dominic_newton.presets import smoke_cfg

# ---------------------------------------------------------------------------------------------------------------------
# value kinds


def is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def is_num(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def edged(pred, edges):
    """Attach the values on and next to the boundary of what ``pred`` allows (the per-field test draws them)."""
    pred.edges = list(edges)
    return pred


edged.with_edges = lambda edges: lambda pred: edged(pred, edges)


def int_in(lo, hi=None):
    edges = [lo - 1, lo, lo + 1, float(lo), True] + ([] if hi is None else [hi - 1, hi, hi + 1])
    return edged(lambda v, c=None: is_int(v) and v >= lo and (hi is None or v <= hi), edges)


def num_in(lo, hi=None, lo_open=False, hi_open=False):
    def ok(v, c=None):
        if not is_num(v):
            return False
        if (v <= lo) if lo_open else (v < lo):
            return False
        return hi is None or ((v < hi) if hi_open else (v <= hi))

    edges = [lo, math.nextafter(lo, -math.inf), math.nextafter(lo, math.inf), math.nan, math.inf, -math.inf, "1"]
    if hi is not None:
        edges += [hi, math.nextafter(hi, -math.inf), math.nextafter(hi, math.inf)]
    return edged(ok, edges)


def optional(pred):
    """None, or what ``pred`` allows."""
    return edged(lambda v, c=None: v is None or pred(v), [None, *pred.edges])


def one_of(*choices):
    edges = [choices[0].upper(), choices[0] + " ", "", None, 0]
    return edged(lambda v, c=None: isinstance(v, str) and v in choices, edges)


ANY_SCALAR = st.one_of(st.none(), st.booleans(), st.text(max_size=3), st.just([1]))
WIDE_INT = st.one_of(
    st.integers(-3, 40),
    st.integers(-(2**40), 2**40),
    st.sampled_from([2**20, 2**20 + 1, 2**31 - 1, 2**31, 1024, 1025]),
    st.floats(allow_nan=True, allow_infinity=True, width=32),
    ANY_SCALAR,
)
WIDE_FLOAT = st.one_of(
    st.floats(min_value=-3.0, max_value=3.0),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, 1.0, -0.0, 1e-9, 1 - 1e-12, 1.0 + 1e-12, float("nan"), float("inf"), -float("inf")]),
    st.integers(-3, 3),
    ANY_SCALAR,
)
WIDE_STR = st.one_of(
    st.sampled_from(["", "x", "VDW", "Flat", "cpu ", "cuda:", "cuda:-1"]), st.integers(0, 3), st.none()
)
WIDE_BOOL = st.one_of(st.booleans(), st.integers(0, 1), st.sampled_from(["True", None, 1.0]))
WIDE_TRIPLE = st.one_of(
    st.lists(st.one_of(st.floats(min_value=-1.0, max_value=4.0), st.floats(allow_nan=True)), max_size=4).map(tuple),
    st.tuples(WIDE_FLOAT, WIDE_FLOAT, WIDE_FLOAT),
    ANY_SCALAR,
)


def triple(pred):
    return lambda v, c=None: isinstance(v, (tuple, list)) and len(v) == 3 and all(is_num(x) and pred(x) for x in v)


# ---------------------------------------------------------------------------------------------------------------------
# TrainCfg: (path, flag, valid values, arbitrary values, allowed(value, cfg))


def _paths(tmp: Path) -> dict:
    run_with_ckpt = tmp / "old_run"
    (run_with_ckpt / "checkpoints").mkdir(parents=True, exist_ok=True)
    (run_with_ckpt / "checkpoints" / "latest.pt").write_bytes(b"x")
    afile = tmp / "afile.pt"
    afile.write_bytes(b"x")
    blocked = tmp / "blocked"
    blocked.mkdir(exist_ok=True)
    (blocked / "checkpoints").write_bytes(b"x")
    empty = tmp / "empty_dir"
    empty.mkdir(exist_ok=True)
    return dict(
        new_run=str(tmp / "new" / "run"),
        run_with_ckpt=str(run_with_ckpt),
        afile=str(afile),
        blocked=str(blocked),
        empty=str(empty),
        missing=str(tmp / "missing.pt"),
    )


def _device_ok(v, c=None):
    if v is None or v == "cpu":
        return True
    if not isinstance(v, str) or not (v == "cuda" or (v.startswith("cuda:") and v[5:].isdigit())):
        return False
    index = int(v[5:]) if ":" in v else 0
    return index < torch.cuda.device_count()


def train_own_fields(p: dict) -> list:
    def resume_ok(v, c):
        if v is None:
            return True
        q = Path(v)
        names = ("latest.pt", "compact.pt")
        return q.is_file() or any((d / f).is_file() for d in (q / "checkpoints", q) for f in names)

    def run_dir_ok(v, c):
        return v not in (p["afile"], p["blocked"])  # a file, or a run dir whose checkpoints/ is a file

    @edged.with_edges([0, 1, 2, 1024, 1025, 2.0])
    def skills_ok(v, c):
        s = c.schedule
        return int_in(1, 1024)(v) and (v >= 2 or (s.warm_start_iterations == 0 and s.diversity_iterations == 0))

    @edged.with_edges([0, 1, 4, 10**7, 2.0])
    def minibatches_ok(v, c):
        return int_in(1, c.env.num_envs * c.schedule.num_steps_per_env)(v)

    @edged.with_edges([-10.0, 10.0, 1.0, -1.0, 10.5, math.nan, math.inf])
    def mu_init_ok(v, c):
        return is_num(v) and -c.dominic.mu_clamp <= v <= c.dominic.mu_clamp

    @edged.with_edges([0, -1, 1, 10**8, 10**8 + 1])
    def expert_iters_ok(v, c):
        s = c.schedule
        total = v + s.warm_start_iterations + s.diversity_iterations if is_int(v) else 0
        return int_in(0, 10**8)(v) and (v >= 1 or c.expert is not None or c.resume is not None or total == 0)

    def expert_ok(v, c):
        return v is None or (Path(v).is_file() and c.resume is None)

    @edged.with_edges([(), (0,), (1,), (65536,), (65537,), (8,) * 16, (8,) * 17, (8.0,), (True,), [8, 8]])
    def hidden_ok(v, c):
        return isinstance(v, (tuple, list)) and 1 <= len(v) <= 16 and all(int_in(1, 65536)(h) for h in v)

    paths = st.sampled_from(list(p.values()) + [None])
    f = st.floats
    return [
        ("preset", "preset", st.sampled_from(["paper", "cpu", "smoke"]), WIDE_STR, one_of("paper", "cpu", "smoke")),
        (
            "device",
            "device",
            st.sampled_from([None, "cpu"]),
            st.one_of(WIDE_STR, st.sampled_from(["cuda", "cuda:0", "tpu"])),
            _device_ok,
        ),  # noqa: E501
        ("seed", "seed", st.integers(0, 2**31 - 1), WIDE_INT, int_in(0, 2**31 - 1)),
        (
            "viz",
            "viz",
            st.sampled_from(["none", "save", "spawn", "web"]),
            WIDE_STR,
            one_of("none", "save", "spawn", "web"),
        ),  # noqa: E501
        (
            "torch_threads",
            "torch-threads",
            st.one_of(st.none(), st.integers(1, 64)),
            WIDE_INT,
            lambda v, c: v is None or int_in(1, 4096)(v),
        ),
        ("log_interval", "log-interval", st.integers(1, 100), WIDE_INT, int_in(1)),
        ("run_dir", "run-dir", st.sampled_from([None, p["new_run"], p["run_with_ckpt"]]), paths, run_dir_ok),
        ("resume", "resume", st.just(None), paths, resume_ok),
        ("expert", "expert", st.just(None), paths, expert_ok),
        ("dominic.num_skills", "dominic.num-skills", st.integers(2, 1024), WIDE_INT, skills_ok),
        (
            "dominic.alpha",
            "dominic.alpha",
            st.tuples(*[f(min_value=1e-6, max_value=1.0)] * 3),
            WIDE_TRIPLE,
            triple(lambda a: 0 < a <= 1),
        ),
        ("dominic.l0", "dominic.l0", f(min_value=1e-6, max_value=100.0), WIDE_FLOAT, num_in(0, lo_open=True)),
        (
            "dominic.intrinsic",
            "dominic.intrinsic",
            st.sampled_from(["repulsive", "vdw"]),
            WIDE_STR,
            one_of("repulsive", "vdw"),
        ),  # noqa: E501
        (
            "dominic.mask_keep_prob",
            "dominic.mask-keep-prob",
            f(min_value=1e-6, max_value=1.0),
            WIDE_FLOAT,
            num_in(0, 1, lo_open=True),
        ),
        ("dominic.mask_seed", "dominic.mask-seed", st.integers(0, 2**31 - 1), WIDE_INT, int_in(0, 2**31 - 1)),
        (
            "dominic.skill_assignment",
            "dominic.skill-assignment",
            st.sampled_from(["fixed", "resample"]),
            WIDE_STR,
            one_of("fixed", "resample"),
        ),
        (
            "dominic.lagrange_update",
            "dominic.lagrange-update",
            st.sampled_from(["adam", "pid"]),
            WIDE_STR,
            one_of("adam", "pid"),
        ),
        *[
            (f"dominic.pid_{k}", f"dominic.pid-{k}", f(min_value=0.0, max_value=100.0), WIDE_FLOAT, num_in(0))
            for k in ("kp", "ki", "kd")
        ],
        (
            "dominic.constraint_margin",
            "dominic.constraint-margin",
            f(min_value=0.0, max_value=0.5),
            WIDE_FLOAT,
            num_in(0, 0.5),
        ),
        (
            "dominic.lagrange_lr",
            "dominic.lagrange-lr",
            f(min_value=1e-8, max_value=1.0),
            WIDE_FLOAT,
            num_in(0, lo_open=True),
        ),  # noqa: E501
        ("dominic.mu_clamp", "dominic.mu-clamp", f(min_value=1.0, max_value=10.0), WIDE_FLOAT, num_in(0, lo_open=True)),  # noqa: E501
        ("dominic.mu_init", "dominic.mu-init", f(min_value=-1.0, max_value=1.0), WIDE_FLOAT, mu_init_ok),
        (
            "dominic.diversity_entropy_coef",
            "dominic.diversity-entropy-coef",
            st.one_of(st.none(), f(min_value=0.0, max_value=0.1)),
            WIDE_FLOAT,
            optional(num_in(0)),
        ),
        (
            "dominic.value_avg_decay",
            "dominic.value-avg-decay",
            f(min_value=0.0, max_value=0.999),
            WIDE_FLOAT,
            num_in(0, 1, hi_open=True),
        ),
        (
            "dominic.gamma_sf",
            "dominic.gamma-sf",
            f(min_value=0.0, max_value=0.999),
            WIDE_FLOAT,
            num_in(0, 1, hi_open=True),
        ),  # noqa: E501
        ("dominic.sf_lr", "dominic.sf-lr", f(min_value=1e-8, max_value=1.0), WIDE_FLOAT, num_in(0, lo_open=True)),
        (
            "dominic.group_weights",
            "dominic.group-weights",
            st.tuples(*[f(min_value=0.0, max_value=10.0)] * 3),
            WIDE_TRIPLE,
            triple(lambda w: w >= 0),
        ),
        (
            "dominic.intrinsic_weight",
            "dominic.intrinsic-weight",
            f(min_value=0.0, max_value=100.0),
            WIDE_FLOAT,
            num_in(0),
        ),  # noqa: E501
        (
            "dominic.initial_state_buffer",
            "dominic.initial-state-buffer",
            st.integers(1, 10000),
            WIDE_INT,
            int_in(1, 2**22),
        ),
        ("ppo.num_epochs", "ppo.num-epochs", st.integers(1, 1000), WIDE_INT, int_in(1, 1000)),
        ("ppo.num_minibatches", "ppo.num-minibatches", st.integers(1, 4), WIDE_INT, minibatches_ok),
        ("ppo.clip_coef", "ppo.clip-coef", f(min_value=1e-6, max_value=1.0), WIDE_FLOAT, num_in(0, 1, lo_open=True)),
        ("ppo.entropy_coef", "ppo.entropy-coef", f(min_value=0.0, max_value=1.0), WIDE_FLOAT, num_in(0)),
        ("ppo.value_coef", "ppo.value-coef", f(min_value=0.0, max_value=10.0), WIDE_FLOAT, num_in(0)),
        (
            "ppo.learning_rate",
            "ppo.learning-rate",
            f(min_value=1e-8, max_value=1.0),
            WIDE_FLOAT,
            num_in(0, 1, lo_open=True),
        ),  # noqa: E501
        ("ppo.gamma", "ppo.gamma", f(min_value=0.0, max_value=0.999), WIDE_FLOAT, num_in(0, 1, hi_open=True)),
        ("ppo.gae_lambda", "ppo.gae-lambda", f(min_value=0.0, max_value=1.0), WIDE_FLOAT, num_in(0, 1)),
        (
            "ppo.max_grad_norm",
            "ppo.max-grad-norm",
            f(min_value=1e-6, max_value=100.0),
            WIDE_FLOAT,
            num_in(0, lo_open=True),
        ),  # noqa: E501
        (
            "ppo.use_clipped_value_loss",
            "ppo.use-clipped-value-loss",
            st.booleans(),
            WIDE_BOOL,
            lambda v, c: isinstance(v, bool),
        ),  # noqa: E501
        ("ppo.cuda_graph", "ppo.cuda-graph", st.booleans(), WIDE_BOOL, lambda v, c: isinstance(v, bool)),
        (
            "ppo.rollout_cuda_graph",
            "ppo.rollout-cuda-graph",
            st.booleans(),
            WIDE_BOOL,
            lambda v, c: isinstance(v, bool),
        ),
        (
            "ppo.update_precision",
            "ppo.update-precision",
            st.sampled_from(["float32", "tfloat32", "bfloat16"]),
            WIDE_STR,
            one_of("float32", "tfloat32", "bfloat16"),
        ),
        (
            "ppo.weight_grad_splits",
            "ppo.weight-grad-splits",
            st.one_of(st.none(), st.integers(1, 1024)),
            WIDE_INT,
            lambda v, c: v is None or int_in(1, 1024)(v),
        ),
        (
            "network.hidden",
            "network.hidden",
            st.lists(st.integers(1, 512), min_size=1, max_size=4).map(tuple),
            st.one_of(st.lists(WIDE_INT, max_size=18).map(tuple), ANY_SCALAR),
            hidden_ok,
        ),
        ("network.init_log_std", "network.init-log-std", f(min_value=-20.0, max_value=5.0), WIDE_FLOAT, num_in(-20, 5)),
        ("schedule.num_steps_per_env", "schedule.num-steps-per-env", st.integers(1, 100), WIDE_INT, int_in(1, 10_000)),
        ("schedule.expert_iterations", "schedule.expert-iterations", st.integers(1, 10**8), WIDE_INT, expert_iters_ok),
        (
            "schedule.warm_start_iterations",
            "schedule.warm-start-iterations",
            st.integers(0, 10**8),
            WIDE_INT,
            int_in(0, 10**8),
        ),
        (
            "schedule.diversity_iterations",
            "schedule.diversity-iterations",
            st.integers(0, 10**8),
            WIDE_INT,
            int_in(0, 10**8),
        ),
        (
            "schedule.reinit_after_expert",
            "schedule.reinit-after-expert",
            st.booleans(),
            WIDE_BOOL,
            lambda v, c: isinstance(v, bool),
        ),
        ("schedule.save_interval", "schedule.save-interval", st.integers(1, 10**6), WIDE_INT, int_in(1)),
        ("schedule.keep_checkpoints", "schedule.keep-checkpoints", st.integers(0, 10**6), WIDE_INT, int_in(0, 10**6)),
        ("schedule.feasible_window", "schedule.feasible-window", st.integers(1, 10**6), WIDE_INT, int_in(1, 10**6)),
        (
            "schedule.expert_stop",
            "schedule.expert-stop",
            st.sampled_from(["plateau", "fixed"]),
            WIDE_STR,
            one_of("plateau", "fixed"),
        ),
        (
            "schedule.expert_min_iterations",
            "schedule.expert-min-iterations",
            st.integers(0, 10**8),
            WIDE_INT,
            int_in(0, 10**8),
        ),
        (
            "schedule.expert_plateau_window",
            "schedule.expert-plateau-window",
            st.integers(1, 10**6),
            WIDE_INT,
            int_in(1, 10**6),
        ),
        (
            "schedule.expert_plateau_gain",
            "schedule.expert-plateau-gain",
            f(min_value=0.0, max_value=1.0),
            WIDE_FLOAT,
            num_in(0, 1),
        ),
    ]


def train_fields(p: dict) -> list:
    return train_own_fields(p) + env_rows_of_train()


def env_rows_of_train() -> list:
    """The env, robot and sim tables below as rows of TrainCfg (``env.<field>``, ``env.robot.<field>``,
    ``env.sim.<field>``); at least 4 worlds, so that every valid minibatch count fits the batch."""

    def of_env(pred):
        return edged(lambda v, c: pred(v, c.env), getattr(pred, "edges", []))

    def of_robot(pred):
        return edged(lambda v, c: pred(v, c.env.robot), getattr(pred, "edges", []))

    def of_sim(name, pred):
        def ok(v, c):
            if name == "box_pair_columns" and v is not None and c.env.sim.terrain_collision == "boxes":
                # LocalNavEnvCfg: culled box pairs only where every world keeps its column
                return pred(v, c.env.sim) and not (c.env.curriculum and c.env.curriculum_finish == "spread")
            return pred(v, c.env.sim)

        return edged(ok, getattr(pred, "edges", []))

    rows = []
    for name, valid, wide, pred in env_fields():
        valid = st.integers(4, 4096) if name == "num_envs" else valid
        rows.append((f"env.{name}", f"env.{dashed(name)}", valid, wide, of_env(pred)))
    for name, valid, wide, pred in robot_fields():
        rows.append((f"env.robot.{name}", f"env.robot.{dashed(name)}", valid, wide, of_robot(pred)))
    for name, valid, wide, pred in sim_fields():
        # a column count is valid only where the worlds keep their columns: a valid draw keeps None
        valid = st.none() if name == "box_pair_columns" else valid
        rows.append((f"env.sim.{name}", f"env.sim.{dashed(name)}", valid, wide, of_sim(name, pred)))
    return rows


def dashed(name: str) -> str:
    return name.replace("_", "-")


def _set(cfg, path: str, value) -> None:
    """Set a field anywhere in the tree, frozen configs (env, robot) included: what validate() must then catch."""
    *parents, name = path.split(".")
    obj = cfg
    for part in parents:
        obj = getattr(obj, part)
    object.__setattr__(obj, name, value)


def _get(cfg, path: str):
    obj = cfg
    for part in path.split("."):
        obj = getattr(obj, part)
    return obj


@pytest.fixture(scope="module")
def paths(tmp_path_factory):
    return _paths(tmp_path_factory.mktemp("cfg_paths"))


def test_the_table_covers_every_train_field(paths):
    """A new field without a row here would go untested: every leaf field of TrainCfg (env, robot and sim too) has
    one."""

    def leaves(obj, prefix=""):
        out = set()
        for f in dataclasses.fields(obj):
            sub = getattr(obj, f.name)
            out |= leaves(sub, f"{prefix}{f.name}.") if dataclasses.is_dataclass(sub) else {prefix + f.name}
        return out

    assert leaves(smoke_cfg()) == {row[0] for row in train_fields(paths)}


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_train_cfg_refuses_exactly_the_invalid_configs_naming_a_bad_flag(paths, data):
    rows = train_fields(paths)
    cfg = smoke_cfg()
    for path, _, valid, _, _ in rows:
        _set(cfg, path, data.draw(valid, label=path))
    cfg.validate()  # every valid config passes
    chosen = data.draw(st.lists(st.sampled_from(range(len(rows))), max_size=2, unique=True), label="mutated")
    for i in chosen:
        _set(cfg, rows[i][0], data.draw(rows[i][3], label=rows[i][0]))
    _check_train(cfg, rows)


_NO_PATHS = dict.fromkeys(("new_run", "run_with_ckpt", "afile", "blocked", "empty", "missing"), "")
# the env's own rows run one by one below (test_each_env_field...); here a few of them as flags of the whole tree
TRAIN_ROW_IDS = [row[0] for row in train_own_fields(_NO_PATHS)]
TRAIN_ROW_IDS += ["env.num_envs", "env.decimation", "env.sigma_torque", "env.robot.kp", "env.robot.urdf"]


@pytest.mark.parametrize("path", TRAIN_ROW_IDS)
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_each_train_field_on_and_beside_its_bounds(paths, path, data):
    """One field at a time, drawn mostly from the values on and next to its bounds: allowed iff the table says."""
    rows = train_fields(paths)
    row = next(r for r in rows if r[0] == path)
    cfg = smoke_cfg()
    for p, _, valid, _, _ in rows:
        _set(cfg, p, data.draw(valid, label=p))
    edges = getattr(row[4], "edges", [])
    wide = st.one_of(st.sampled_from(edges), row[3]) if edges else row[3]
    value = data.draw(wide, label=path)
    _set(cfg, path, value)
    _check_train(cfg, rows)


def _check_train(cfg, rows):
    def allowed(row) -> bool:
        try:
            return bool(row[4](_get(cfg, row[0]), cfg))
        except Exception:  # undefined because another field is invalid (e.g. a str num_envs): not allowed
            return False

    bad = [row for row in rows if not allowed(row)]
    if not bad:
        cfg.validate()
        return
    with pytest.raises(ValueError) as info:
        cfg.validate()
    msg = str(info.value)
    assert "\n" not in msg and "allowed" in msg, msg
    named = [row for row in bad if msg.startswith(f"--{row[1]}:")]
    assert named, (msg, [row[1] for row in bad])
    value = _get(cfg, named[0][0])
    if isinstance(value, (int, float, str)) and not (isinstance(value, float) and math.isnan(value)):
        assert repr(value) in msg, msg
    elif isinstance(value, float):
        assert "nan" in msg


# ---------------------------------------------------------------------------------------------------------------------
# LocalNavEnvCfg, Solo12Cfg and SimCfg: (field, valid values, arbitrary values, allowed(value, cfg))


def env_fields() -> list:
    from dominic_newton.env import FEATURE_KINDS
    from dominic_newton.terrains import TERRAIN_KINDS

    f = st.floats

    @edged.with_edges([0, 2, 3, 4, 5, 16, 17, 18, 4.0])
    def decimation_ok(v, c):
        delay = c.robot.actuator_delay_substeps if hasattr(c, "robot") else 3  # the env table keeps the default robot
        return int_in(2, 16)(v) and v % 2 == 0 and v >= delay

    @edged.with_edges([0.0, 0.01, 0.04, 0.08, 3600.0, 3600.5, math.nan])
    def episode_ok(v, c):
        return is_num(v) and 2 * c.sim_dt * c.decimation <= v <= 3600

    @edged.with_edges([0.0, -1e-9, 1.0, 3600.0, 1e9, math.nan])
    def window_ok(v, c):
        return is_num(v) and 0 <= v <= c.episode_length_s

    @edged.with_edges([0.0, 2.0, 2.12, 2.1214, 3.0, 1e3, 1e3 + 1, -1.0, math.nan])
    def spawn_ok(v, c):
        # the barrier ring (inner radius 3 m) must clear the spawn square's corners
        return num_in(0, 1e3)(v) and (c.terrain not in ("barrier", "mixed") or math.sqrt(2) * v < 3.0)

    def pair(lo, hi):
        def ok(v, c=None):
            return (
                isinstance(v, (tuple, list)) and len(v) == 2 and all(is_num(x) for x in v) and lo <= v[0] <= v[1] <= hi
            )

        eps = 1e-9
        return edged(
            ok, [(lo, hi), (hi, lo), (lo - eps, hi), (lo, hi + eps), (lo, lo), (math.nan, hi), (lo,), [lo, hi]]
        )

    def wide_pair():
        return st.one_of(st.tuples(WIDE_FLOAT, WIDE_FLOAT), st.lists(f(-1, 3), max_size=3).map(tuple), ANY_SCALAR)

    def valid_pair(lo, hi):
        return st.tuples(f(lo, hi), f(lo, hi)).map(lambda t: tuple(sorted(t)))

    nonneg = [
        "noise_lin_vel", "noise_ang_vel", "noise_joint_pos", "noise_joint_vel", "noise_gravity", "noise_heights",
        "noise_command", "push_interval_s", "push_lin_vel", "push_ang_vel", "joint_pos_noise", "joint_vel_noise",
        "base_vel_noise", "target_height",
    ]  # fmt: skip
    sigmas = [
        "sigma_action_rate", "sigma_contact", "sigma_foot_force", "sigma_gravity", "sigma_torque", "sigma_stall",
        "sigma_joint_default",
    ]  # fmt: skip
    optional_count = lambda v, c: v is None or int_in(1, 1000)(v)  # noqa: E731

    box_max, eval_box = optional(num_in(0, 1)), optional(num_in(0, 1, lo_open=True))

    @edged.with_edges([None, 0, 1, 2, 3, 7, 2**20, 2**20 + 1, 2.0, True])
    def member_worlds_ok(v, c):
        return v is None or (int_in(1, 2**20)(v) and is_num(c.num_envs) and c.num_envs % v == 0)

    rows = [
        ("num_envs", st.integers(1, 4096), WIDE_INT, int_in(1, 2**20)),
        ("member_worlds", st.one_of(st.none(), st.just(1)), WIDE_INT, member_worlds_ok),
        ("terrain", st.sampled_from(TERRAIN_KINDS), WIDE_STR, one_of(*TERRAIN_KINDS)),
        ("terrain_rows", st.one_of(st.none(), st.integers(1, 1000)), WIDE_INT, optional_count),
        ("terrain_cols", st.one_of(st.none(), st.integers(1, 1000)), WIDE_INT, optional_count),
        ("terrain_seed", st.integers(0, 2**31 - 1), WIDE_INT, int_in(0, 2**31 - 1)),
        ("terrain_box_height_max", st.one_of(st.none(), f(0.0, 1.0)), WIDE_FLOAT, box_max),
        ("terrain_eval_box_height", st.one_of(st.none(), f(1e-3, 1.0)), WIDE_FLOAT, eval_box),
        ("features", st.sampled_from(FEATURE_KINDS), WIDE_STR, one_of(*FEATURE_KINDS)),
        ("seed", st.integers(0, 2**31 - 1), WIDE_INT, int_in(0, 2**31 - 1)),
        ("sim_dt", f(1e-4, 0.02), WIDE_FLOAT, num_in(1e-4, 0.02)),
        ("decimation", st.sampled_from([4, 6, 8, 16]), WIDE_INT, decimation_ok),
        ("episode_length_s", f(1.0, 3600.0), st.one_of(WIDE_FLOAT, f(0, 0.1)), episode_ok),
        ("task_window_s", f(0.0, 1.0), WIDE_FLOAT, window_ok),
        ("random_episode_start", st.booleans(), WIDE_BOOL, lambda v, c: isinstance(v, bool)),
        ("observation_noise", st.booleans(), WIDE_BOOL, lambda v, c: isinstance(v, bool)),
        ("curriculum", st.booleans(), WIDE_BOOL, lambda v, c: isinstance(v, bool)),
        ("curriculum_finish", st.sampled_from(["spread", "clamp"]), WIDE_STR, one_of("spread", "clamp")),
        ("target_sampling", st.sampled_from(["area", "radius"]), WIDE_STR, one_of("area", "radius")),
        ("terrain_probe", st.sampled_from(["3x3", "centre"]), WIDE_STR, one_of("3x3", "centre")),
        ("action_rate_of", st.sampled_from(["joint_targets", "actions"]), WIDE_STR, one_of("joint_targets", "actions")),
        *[(n, f(0.0, 1e3), WIDE_FLOAT, num_in(0, 1e3)) for n in nonneg],
        ("spawn_xy", f(0.0, 2.0), WIDE_FLOAT, spawn_ok),
        *[(n, f(1e-3, 1e6), WIDE_FLOAT, num_in(1e-3, 1e6)) for n in ("obs_clip", "action_clip", "max_base_speed")],
        ("min_base_height", f(0.0, 1.0), WIDE_FLOAT, num_in(0, 1)),
        ("friction_range", valid_pair(0.0, 10.0), wide_pair(), pair(0.0, 10.0)),
        ("added_mass_range", valid_pair(-2.0, 10.0), wide_pair(), pair(-2.0, 10.0)),
        ("target_radius", valid_pair(0.0, 100.0), wide_pair(), pair(0.0, 100.0)),
        *[(n, f(1e-5, 1e9), WIDE_FLOAT, num_in(1e-6, 1e9, lo_open=True)) for n in sigmas],
        ("stall_speed", f(0.0, 10.0), WIDE_FLOAT, num_in(0, 10)),
        ("joint_default_cap", f(1e-6, 1.0), WIDE_FLOAT, num_in(1e-6, 1)),
        ("reach_radius", f(1e-3, 10.0), WIDE_FLOAT, num_in(1e-3, 10)),
        ("contact_threshold", f(0.0, 1e3), WIDE_FLOAT, num_in(0, 1e3)),
    ]
    return rows


def robot_fields() -> list:
    f = st.floats
    positive = num_in(0, lo_open=True)
    angle = num_in(0, 2 * math.pi, lo_open=True)

    @edged.with_edges([None, "", "/nonexistent/solo12.urdf", 0])
    def urdf_ok(v, c):
        return v is None or (isinstance(v, str) and Path(v).is_file())

    @edged.with_edges([(0.45, 0.1, 0.04), (0.0, 0.1, 0.1), (2.0, 2.0, 2.0), (2.1, 1.0, 1.0), (1.0, 1.0), [1, 1, 1]])
    def box_ok(v, c):
        return triple(lambda x: 0 < x <= 2)(v)

    return [
        ("urdf", st.just(None), st.one_of(st.none(), WIDE_STR), urdf_ok),
        *[
            (n, f(1e-3, 100.0), WIDE_FLOAT, positive)
            for n in ("kp", "kd", "torque_limit", "action_scale", "spawn_height", "foot_radius", "leg_capsule_radius")
        ],
        ("actuator_delay_substeps", st.integers(0, 4), WIDE_INT, int_in(0, 16)),
        ("armature", f(0.0, 10.0), WIDE_FLOAT, num_in(0, 10)),
        *[(n, f(1e-3, 6.0), WIDE_FLOAT, angle) for n in ("hip_clamp", "thigh_clamp", "knee_clamp")],
        ("base_box", st.tuples(*[f(1e-3, 2.0)] * 3), WIDE_TRIPLE, box_ok),
        ("foot_offset_z", f(-1.0, 1.0), WIDE_FLOAT, num_in(-1, 1)),
    ]


def sim_fields() -> list:
    from dominic_newton.sim_cfg import TERRAIN_COLLISIONS

    f = st.floats
    return [
        ("contact_gap", f(1e-4, 0.2), WIDE_FLOAT, num_in(0, 0.2, lo_open=True)),
        ("terrain_collision", st.sampled_from(TERRAIN_COLLISIONS), WIDE_STR, one_of(*TERRAIN_COLLISIONS)),
        ("heightfield_resolution", f(0.005, 0.5), WIDE_FLOAT, num_in(0.005, 0.5)),
        ("box_pair_columns", st.one_of(st.none(), st.integers(0, 1000)), WIDE_INT, optional(int_in(0, 1000))),
        ("contacts_per_world", st.one_of(st.none(), st.integers(1, 4096)), WIDE_INT, optional(int_in(1, 4096))),
        ("constraints_per_world", st.one_of(st.none(), st.integers(1, 16384)), WIDE_INT, optional(int_in(1, 16384))),
        (
            "triangle_pairs_per_collider",
            st.one_of(st.none(), st.integers(1, 4096)),
            WIDE_INT,
            optional(int_in(1, 4096)),
        ),
        ("solver_iterations", st.integers(1, 1000), WIDE_INT, int_in(1, 1000)),
        ("ls_iterations", st.integers(1, 1000), WIDE_INT, int_in(1, 1000)),
    ]


def test_the_tables_cover_every_env_and_robot_field():
    from dominic_newton.env import LocalNavEnvCfg
    from dominic_newton.robot import Solo12Cfg
    from dominic_newton.sim_cfg import SimCfg

    assert {f.name for f in dataclasses.fields(LocalNavEnvCfg)} - {"robot", "sim"} == {row[0] for row in env_fields()}
    assert {f.name for f in dataclasses.fields(Solo12Cfg)} == {row[0] for row in robot_fields()}
    assert {f.name for f in dataclasses.fields(SimCfg)} == {row[0] for row in sim_fields()}


@settings(max_examples=400, deadline=None)
@given(data=st.data())
def test_env_cfg_refuses_exactly_the_invalid_configs_naming_a_bad_flag(data):
    from dominic_newton.env import LocalNavEnvCfg

    rows = env_fields()
    values = {name: data.draw(valid, label=name) for name, valid, _, _ in rows}
    values["task_window_s"] = min(values["task_window_s"], values["episode_length_s"])
    LocalNavEnvCfg(**values)  # every valid config is accepted
    chosen = data.draw(st.lists(st.sampled_from(range(len(rows))), max_size=2, unique=True), label="mutated")
    for i in chosen:
        values[rows[i][0]] = data.draw(rows[i][2], label=rows[i][0])
    _check_cfg(values, rows, "env.")


@settings(max_examples=200, deadline=None)
@given(data=st.data())
def test_robot_cfg_refuses_exactly_the_invalid_configs_naming_a_bad_flag(data):
    rows = robot_fields()
    values = {name: data.draw(valid, label=name) for name, valid, _, _ in rows}
    chosen = data.draw(st.lists(st.sampled_from(range(len(rows))), max_size=2, unique=True), label="mutated")
    for i in chosen:
        values[rows[i][0]] = data.draw(rows[i][2], label=rows[i][0])
    _check_cfg(values, rows, "env.robot.")


@settings(max_examples=200, deadline=None)
@given(data=st.data())
def test_sim_cfg_refuses_exactly_the_invalid_configs_naming_a_bad_flag(data):
    rows = sim_fields()
    values = {name: data.draw(valid, label=name) for name, valid, _, _ in rows}
    chosen = data.draw(st.lists(st.sampled_from(range(len(rows))), max_size=2, unique=True), label="mutated")
    for i in chosen:
        values[rows[i][0]] = data.draw(rows[i][2], label=rows[i][0])
    _check_cfg(values, rows, "env.sim.")


ENV_ROW_IDS = [
    "num_envs", "member_worlds", "terrain", "terrain_rows", "terrain_seed", "terrain_box_height_max",
    "terrain_eval_box_height", "features", "seed", "sim_dt", "decimation",
    "episode_length_s", "task_window_s", "observation_noise", "noise_joint_vel", "push_interval_s", "spawn_xy",
    "obs_clip", "max_base_speed", "min_base_height", "friction_range", "added_mass_range", "target_radius",
    "sigma_torque", "joint_default_cap", "reach_radius", "contact_threshold",
]  # fmt: skip


@pytest.mark.parametrize("name", ENV_ROW_IDS)
@settings(max_examples=20, deadline=None)
@given(data=st.data())
def test_each_env_field_on_and_beside_its_bounds(name, data):
    rows = env_fields()
    row = next(r for r in rows if r[0] == name)
    values = {n: data.draw(valid, label=n) for n, valid, _, _ in rows}
    values["task_window_s"] = min(values["task_window_s"], values["episode_length_s"])
    edges = getattr(row[3], "edges", [])
    values[name] = data.draw(st.one_of(st.sampled_from(edges), row[2]) if edges else row[2], label=name)
    _check_cfg(values, rows, "env.")


@pytest.mark.parametrize("name", ["urdf", "kp", "actuator_delay_substeps", "knee_clamp", "base_box"])
@settings(max_examples=20, deadline=None)
@given(data=st.data())
def test_each_robot_field_on_and_beside_its_bounds(name, data):
    rows = robot_fields()
    row = next(r for r in rows if r[0] == name)
    values = {n: data.draw(valid, label=n) for n, valid, _, _ in rows}
    edges = getattr(row[3], "edges", [])
    values[name] = data.draw(st.one_of(st.sampled_from(edges), row[2]) if edges else row[2], label=name)
    _check_cfg(values, rows, "env.robot.")


@pytest.mark.parametrize("name", ["contact_gap", "terrain_collision", "heightfield_resolution", "box_pair_columns"])
@settings(max_examples=20, deadline=None)
@given(data=st.data())
def test_each_sim_field_on_and_beside_its_bounds(name, data):
    rows = sim_fields()
    row = next(r for r in rows if r[0] == name)
    values = {n: data.draw(valid, label=n) for n, valid, _, _ in rows}
    edges = getattr(row[3], "edges", [])
    values[name] = data.draw(st.one_of(st.sampled_from(edges), row[2]) if edges else row[2], label=name)
    _check_cfg(values, rows, "env.sim.")


def _check_cfg(values: dict, rows: list, prefix: str) -> None:
    """Build the config (LocalNavEnvCfg for ``env.``, Solo12Cfg for ``env.robot.``, SimCfg for ``env.sim.``) from
    ``values``: it must fail with one line naming the flag of a field the table does not allow, or pass when the
    table allows every one."""
    from dominic_newton.env import LocalNavEnvCfg
    from dominic_newton.robot import Solo12Cfg
    from dominic_newton.sim_cfg import SimCfg

    cls = {"env.": LocalNavEnvCfg, "env.robot.": Solo12Cfg, "env.sim.": SimCfg}[prefix]
    view = type("Cfg", (), values)

    def allowed(row) -> bool:
        try:
            return bool(row[3](values[row[0]], view))
        except Exception:
            return False

    bad = [row for row in rows if not allowed(row)]
    if not bad:
        cls(**values)
        return
    with pytest.raises(ValueError) as info:
        cls(**values)
    msg = str(info.value)
    assert "\n" not in msg and "allowed" in msg, msg
    named = [row for row in bad if msg.startswith(f"--{prefix}{dashed(row[0])}:")]
    assert named, (msg, [row[0] for row in bad])
    value = values[named[0][0]]
    if isinstance(value, (int, float, str)) and not (isinstance(value, float) and math.isnan(value)):
        assert repr(value) in msg, msg


@settings(max_examples=3, deadline=None, derandomize=True)
@given(
    num_envs=st.integers(1, 4),
    features=st.sampled_from(["velocity_direction", "velocity_joints"]),
    decimation=st.sampled_from([4, 6]),
    sim_dt=st.sampled_from([0.005, 0.004]),
    noise=st.booleans(),
    seed=st.integers(0, 2**31 - 1),
)
def test_valid_env_configs_build_and_step(num_envs, features, decimation, sim_dt, noise, seed):
    """A few valid configs (flat terrain, 1-4 worlds) really build, reset and step with finite outputs."""
    from dominic_newton.env import LocalNavEnv, LocalNavEnvCfg

    cfg = LocalNavEnvCfg(
        num_envs=num_envs,
        terrain="flat",
        features=features,
        decimation=decimation,
        sim_dt=sim_dt,
        observation_noise=noise,
        seed=seed,
    )
    env = LocalNavEnv(cfg, device="cpu")
    obs = env.reset()
    assert obs.shape == (num_envs, 171) and torch.isfinite(obs).all()
    assert env.step_dt == pytest.approx(sim_dt * decimation)
    actions = torch.from_numpy(np.random.default_rng(seed).uniform(-1, 1, (num_envs, 12)).astype(np.float32))
    for _ in range(2):
        obs, rewards, dones, info = env.step(actions)
    assert obs.shape == (num_envs, 171) and rewards.shape == (num_envs, 3) and dones.shape == (num_envs,)
    assert (
        info["features"].shape
        == (num_envs, env.feature_dim)
        == (num_envs, 3 if features == "velocity_direction" else 15)
    )  # noqa: E501
    assert torch.isfinite(obs).all() and torch.isfinite(rewards).all()

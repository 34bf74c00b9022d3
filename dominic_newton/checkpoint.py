"""Checkpoint files: where a run's lives, the atomic write, the safe load (``Checkpoint.open``) with the checks
against a run, and the RNG states in plain types.

Two forms, both written by ``Runner.save`` and both resumable:
  - **full** (``model_<iteration>.pt``, ``latest.pt``): the learner and the simulation with the rollout in flight; a
    run resumed from it repeats the uninterrupted run's iterations exactly on the CPU. Its size grows with the worlds
    (about 20 MB at 4096).
  - **compact** (``compact.pt``, ``expert.pt``): networks, optimisers, multipliers, moving averages, psi, v*, the
    observation normaliser, the RNG states and each world's curriculum row, without the simulation, the rollout or
    the initial-state buffer. A few MB at any number of worlds, so it can be carried between machines and committed.
    Resuming from it starts the simulation afresh (new episodes with random clocks, like a new run, on the saved
    curriculum rows); the initial-state buffer refills within a few iterations, and psi is kept meanwhile.

Loading never runs code from the file: ``torch.load(weights_only=True)`` accepts tensors and plain Python values
only, which is why the NumPy and Python RNG states are stored as a tensor and lists.
"""

from __future__ import annotations

import os
import random
import sys
from pathlib import Path
from types import SimpleNamespace
from typing import TYPE_CHECKING

import numpy as np
import torch

from .algo.ppo import DominicPPO
from .train_cfg import TrainCfg, cfg_from_dict, resolve_checkpoint

if TYPE_CHECKING:
    from .distributed import Ranks

__all__ = [
    "BEST_FEASIBLE",
    "CHECKPOINT_VERSION",
    "Checkpoint",
    "atomic_save",
    "atomic_write",
    "get_rng_state",
    "load_learner",
    "remove_stale_tmp",
    "run_output",
    "set_rng_state",
]

CHECKPOINT_VERSION = 2
"""The layout written and read here: RNG states in plain types (loadable with ``weights_only=True``), a full and a
compact form (the module docstring)."""
REQUIRED_KEYS = ("version", "iteration", "cfg", "alg", "rng")
BEST_FEASIBLE = "best_feasible.pt"
"""The checkpoints/ file of a run's output, its best feasible iterate (``metrics.FeasibleIterate``), compact form."""


class Checkpoint:
    """A checkpoint written by ``Runner.save``, found (``resolve_checkpoint``) and read once (``open``): its state,
    the configuration it was trained with, and its checks against a run.

    ``state`` is the file's dict on the CPU; a learner takes ``state_on(device)``, a copy, so that the checkpoint
    stays as read whatever the run does with its tensors."""

    def __init__(self, path: Path, state: dict):
        self.path = path
        self.state = state

    @classmethod
    def open(cls, path: str | os.PathLike) -> Checkpoint:
        """Read the checkpoint of ``path`` (a file or a run directory, ``resolve_checkpoint``) without unpickling any
        object (``weights_only=True``).

        Raises FileNotFoundError when there is none, ValueError (one line naming the file) when it cannot be read
        (truncated, not a checkpoint, or holding objects other than tensors and plain values) or is of another
        version."""
        p = resolve_checkpoint(path)
        try:
            state = torch.load(p, map_location="cpu", weights_only=True)
        except Exception as e:  # truncated zip, foreign pickle, a planted object: all mean "not one we can use"
            # the library's own text (its advice to load with weights_only=False, say) is not ours to pass on
            raise ValueError(
                f"{p}: not a readable checkpoint (truncated, not written by Runner.save, or holding objects that "
                f"loading would have to run; torch.load raised {type(e).__name__})"
            ) from None
        if not isinstance(state, dict) or any(k not in state for k in REQUIRED_KEYS):
            raise ValueError(f"{p}: not a training checkpoint (expected the entries {', '.join(REQUIRED_KEYS)})")
        if state.get("version") != CHECKPOINT_VERSION:
            raise ValueError(f"{p}: checkpoint version {state.get('version')!r}, expected {CHECKPOINT_VERSION}")
        return cls(p, state)

    @property
    def iteration(self) -> int:
        """The number of completed iterations, i.e. the next one to run."""
        return int(self.state["iteration"])

    @property
    def expert_end(self) -> int | None:
        """The iteration the expert phase ended at: saved, or for a checkpoint of a fixed-length expert that did not
        save it, its config's expert_iterations once the checkpoint is past it; None while the expert runs."""
        if "expert_end" in self.state:
            end = self.state["expert_end"]
            return None if end is None else int(end)
        fixed = int(self.state["cfg"]["schedule"]["expert_iterations"])
        return fixed if self.iteration >= fixed else None

    @property
    def cfg(self) -> TrainCfg:
        """The resolved configuration the checkpoint was trained with (a new ``TrainCfg`` at each call). ValueError
        naming the file when it does not load."""
        try:
            return cfg_from_dict(self.state.get("cfg", {}))
        except (ValueError, TypeError) as e:
            raise ValueError(f"{self.path}: checkpoint's config does not load ({e})") from None

    @property
    def run_dir(self) -> Path | None:
        """The run directory the file lies in (``<run>/checkpoints/<name>``); None for a file elsewhere."""
        return self.path.parent.parent if self.path.parent.name == "checkpoints" else None

    def check_features(self, features: str) -> bool:
        """Whether a run of the feature map ``features`` starting from this checkpoint needs fresh successor features
        (``for_features``): False for the saved run's own, True for others where this is an expert at its end;
        ValueError (one line naming the file and both maps) for other features from any other checkpoint."""
        saved = self.cfg.env.features
        if saved == features:
            return False
        if self.iteration != self.expert_end:
            raise ValueError(
                f"{self.path}: checkpoint has --env.features {saved!r}, this run {features!r}: only an expert at its "
                f"end (expert.pt, its successor features not yet trained) starts a run of other features"
            )
        return True

    def for_features(self, features: str, alg: DominicPPO, member: int | None = None) -> Checkpoint:
        """This checkpoint as the start of a run whose feature map is ``features`` (``--env.features``): itself where
        the saved run's is the same. Else, for an expert at its end (``expert.pt``: the successor features train from
        the warm start on, so an expert's are still their initialisation), a copy whose successor-feature network,
        their optimiser's state and psi are ``alg``'s own fresh ones (member ``member``'s of a stacked learner) and
        whose config names ``features``: a study of the 15-d features from an expert of the 3-d ones. ValueError (one
        line naming the file) for any other checkpoint, whose successor features have trained."""
        if not self.check_features(features):
            return self
        saved_cfg = self.state["cfg"]
        own = alg.state_dict(member=member, initial_states=False)
        saved_alg = self.state["alg"]
        nets = {k: own["nets"][k] if k.startswith("sf.") else v for k, v in saved_alg["nets"].items()}
        alg_state = {**saved_alg, "nets": nets, "sf_optimizer": own["sf_optimizer"], "psi": own["psi"]}
        cfg = {**saved_cfg, "env": {**saved_cfg["env"], "features": features}}
        return Checkpoint(self.path, {**self.state, "alg": alg_state, "cfg": cfg})

    def state_on(self, device: str | torch.device) -> dict:
        """A copy of ``state`` with every tensor on ``device``."""
        return _to(self.state, torch.device(device))

    def check_cfg(self, cfg: TrainCfg, *, resume: bool) -> None:
        """Compare the sizes the checkpoint was trained with to ``cfg``'s before anything is built: the number of
        skills, the hidden layers, the feature map (feature_dim; a new run may change it from an expert at its end,
        ``check_features``) and, for ``resume``, num_envs (the simulation and the rollout in flight belong to that
        many worlds). ValueError naming the file, the flag and both values."""
        saved = self.cfg
        pairs = [
            ("dominic.num-skills", saved.dominic.num_skills, cfg.dominic.num_skills),
            ("network.hidden", list(saved.network.hidden), list(cfg.network.hidden)),
        ]
        if resume:
            pairs.append(("env.features", saved.env.features, cfg.env.features))
            pairs.append(("env.num-envs", saved.env.num_envs, cfg.env.num_envs))
        else:
            self.check_features(cfg.env.features)
        for flag, was, now in pairs:
            if was != now:
                raise ValueError(
                    f"{self.path}: checkpoint has --{flag} {was!r}, this run {now!r} (mismatched checkpoint)"
                )

    def check_sizes(self, alg: DominicPPO, num_envs: int | None) -> None:
        """The tensors of the checkpoint against a learner (a single run's, or each member's of a stacked one):
        observation size, skills, features, groups, network shapes and (resume) the simulation's num_envs.
        ValueError naming the file and the first mismatch."""
        try:
            _compare_sizes(self.state, self.path, alg, num_envs)
        except (KeyError, IndexError, AttributeError, TypeError) as e:
            raise ValueError(f"{self.path}: malformed checkpoint (entry {e} missing or of the wrong kind)") from None

    def share(self, ranks: Ranks | None) -> Checkpoint:
        """The checkpoint as this rank resumes it: a full one of a data-parallel run with this rank's simulation,
        rollout and initial-state buffer where a single run's has them (``ranks`` None: one process). ValueError when
        a full checkpoint was written by another number of ranks (its simulation is split into that many shares)."""
        state = self.state
        size = 1 if ranks is None else ranks.size
        if "ranks" not in state and "env" not in state:
            return self  # compact: the learner and the run's curriculum rows, for any number of ranks
        saved = len(state["ranks"]) if "ranks" in state else 1
        if saved != size:
            raise ValueError(
                f"{self.path}: checkpoint of {saved} data-parallel rank(s), this run has {size} (resume it with "
                f"torchrun --nproc-per-node {saved}, or from the compact form, compact.pt)"
            )
        if ranks is None:
            return self
        share = state["ranks"][ranks.rank]
        alg = {**state["alg"], "initial_states": share["initial_states"]}
        return Checkpoint(self.path, {**state, "alg": alg, "env": share["env"], "rollout": share["rollout"]})


def run_output(path: str | os.PathLike, *, last: bool = False) -> tuple[Path, str]:
    """The checkpoint that stands for a run's skills, where the tools (play_skills, export_skills, sim2sim) take them
    from, and a phrase saying which iterate it is: for a run directory its best feasible iterate
    (``checkpoints/best_feasible.pt``) unless ``last``, else, or where the run saved none, its last
    (``resolve_checkpoint``); a checkpoint file as it is. FileNotFoundError when there is none."""
    p = Path(path)
    if not p.is_dir():
        return resolve_checkpoint(p), "the checkpoint given"
    folder = p / "checkpoints" if (p / "checkpoints").is_dir() else p
    best = folder / BEST_FEASIBLE
    if best.is_file() and not last:
        return best, "the run's best feasible iterate (--last: its last)"
    if last:
        return resolve_checkpoint(p), "the run's last iterate (--last)"
    return resolve_checkpoint(p), (
        "the run's last iterate (it saved no feasible one, in which every skill met every bound, "
        "--schedule.feasible-window iterations in a row)"
    )


def load_learner(path: str | os.PathLike, *, device: str | torch.device = "cpu") -> tuple[Checkpoint, DominicPPO]:
    """The checkpoint of a run directory or checkpoint file (``Checkpoint.open``) and its learner, to act with
    (play_skills, sim2sim, export): a ``DominicPPO`` of one world and no simulation, sized from the checkpoint's
    configuration and tensors (observation, actions, reward groups, features), with its networks, masks, normaliser,
    multipliers, psi and v* on ``device`` (fresh optimisers). ValueError (one line) for a missing, unreadable or
    malformed file."""
    try:
        ckpt = Checkpoint.open(path)
    except FileNotFoundError as err:
        raise ValueError(f"{err} (pass a run directory or a .pt checkpoint file)") from None
    cfg, alg = ckpt.cfg, ckpt.state_on(device)["alg"]
    try:
        sizes = SimpleNamespace(
            num_obs=alg["normalizer"]["mean"].shape[-1],
            num_actions=alg["nets"]["policy.log_std"].shape[-1],
            num_reward_groups=alg["mu"].shape[0],
            feature_dim=alg["psi"].shape[-1],
            num_envs=1,
            device=torch.device(device),
        )
    except (KeyError, IndexError, AttributeError, TypeError) as e:
        raise ValueError(f"{ckpt.path}: malformed checkpoint (entry {e} missing or of the wrong kind)") from None
    algo = DominicPPO.for_env(sizes, dominic=cfg.dominic, ppo=cfg.ppo, network=cfg.network, num_steps=1, seed=cfg.seed)
    algo.load_state_dict(alg, optimizers=False)
    return ckpt, algo


def _to(x, device: torch.device):
    if isinstance(x, torch.Tensor):
        return x.to(device, copy=True)
    if isinstance(x, dict):
        return {k: _to(v, device) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return type(x)(_to(v, device) for v in x)
    return x


def get_rng_state() -> dict:
    """Torch (CPU and CUDA), NumPy and Python RNG states as tensors and lists (safe to load with weights_only)."""
    kind, keys, pos, has_gauss, cached = np.random.get_state()
    version, internal, gauss_next = random.getstate()
    rng = dict(
        torch=torch.get_rng_state(),
        numpy=dict(
            kind=kind,
            keys=torch.from_numpy(keys.astype(np.int64)),
            pos=int(pos),
            has_gauss=int(has_gauss),
            cached_gaussian=float(cached),
        ),
        python=dict(version=version, internal=list(internal), gauss_next=gauss_next),
    )
    if torch.cuda.is_available():
        rng["cuda"] = torch.cuda.get_rng_state_all()
    return rng


def set_rng_state(rng: dict) -> None:
    """Restore ``get_rng_state()``; the CUDA states only where the same number of GPUs is present."""
    torch.set_rng_state(rng["torch"].cpu())
    n = rng["numpy"]
    np.random.set_state(
        (n["kind"], n["keys"].cpu().numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["cached_gaussian"])
    )
    p = rng["python"]
    random.setstate((p["version"], tuple(p["internal"]), p["gauss_next"]))
    if "cuda" in rng and torch.cuda.is_available() and len(rng["cuda"]) == torch.cuda.device_count():
        torch.cuda.set_rng_state_all([s.cpu() for s in rng["cuda"]])


def atomic_write(path: Path, data: bytes) -> None:
    """Write ``path`` through a temporary file, fsynced and renamed: a reader sees the old file or the new one."""
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def atomic_save(state: dict, *paths: Path) -> None:
    """``torch.save`` ``state`` to each of ``paths`` atomically (in order), then make the renames durable."""
    for target in paths:
        tmp = target.with_name(target.name + ".tmp")
        with open(tmp, "wb") as f:
            torch.save(state, f)
            f.flush()
            os.fsync(f.fileno())  # the bytes are on disk before the rename makes them the checkpoint
        os.replace(tmp, target)
    for folder in {p.parent for p in paths}:
        _fsync_dir(folder)


def _fsync_dir(path: Path) -> None:
    """Make a rename in ``path`` durable (POSIX; a no-op where directories cannot be opened)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def remove_stale_tmp(checkpoint_dir: Path) -> None:
    """Delete ``*.tmp`` left by a run killed while saving (never a checkpoint: the rename had not happened)."""
    for tmp in checkpoint_dir.glob("*.tmp"):
        print(f"removing {tmp} (a save interrupted by a kill; the previous checkpoint is intact)", file=sys.stderr)
        tmp.unlink(missing_ok=True)


def _compare_sizes(ckpt: dict, path: Path, alg: DominicPPO, num_envs: int | None) -> None:
    a = ckpt["alg"]

    def bad(what: str) -> None:
        raise ValueError(f"{path}: checkpoint does not match this run: {what}")

    obs = tuple(a["normalizer"]["mean"].shape)
    if obs != (alg.num_obs,):
        bad(f"observation size {obs[0] if obs else obs}, this env has {alg.num_obs}")
    psi = tuple(a["psi"].shape)
    if psi[0] != alg.num_skills:
        bad(f"{psi[0]} skills, this run --dominic.num-skills {alg.num_skills}")
    if psi[1] != alg.feature_dim:
        bad(f"feature_dim {psi[1]}, this run {alg.feature_dim} (--env.features)")
    if tuple(a["mu"].shape) != tuple(alg.mu.shape[len(alg.members) :]):  # a stacked learner: each member's
        bad(f"{a['mu'].shape[0]} reward groups, this env has {alg.num_groups}")
    own = alg.network_shapes()
    for key, value in a["nets"].items():
        if key not in own:
            bad(f"network entry {key!r} unknown to this run's networks")
        if tuple(value.shape) != own[key]:
            bad(f"network {key} has shape {tuple(value.shape)}, this run {own[key]} (--network.hidden?)")
    missing = [k for k in own if k not in a["nets"]]
    if missing:
        bad(f"network entries {missing[:3]} missing")
    env_state = ckpt.get("env")
    if num_envs is not None and env_state is not None and env_state.get("num_envs") != num_envs:
        bad(f"--env.num-envs {env_state.get('num_envs')}, this run {num_envs} (a resumed run keeps its worlds)")

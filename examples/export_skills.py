"""Export every skill of a run as ONNX for a robot controller, with ``policy.json`` beside them.

    python examples/export_skills.py runs/<run> --out /path/to/robot  # its best feasible iterate, or a checkpoint file
    python examples/export_skills.py runs/<run>                       # into <run-dir>/export

Writes ``skill_<z>.onnx`` (raw observation [B, 171] -> action [B, 12]; normaliser and masks inside) and ``policy.json``
(observation layout and scales, the height-scan grid, action scale and clip, default joint angles, PD gains, control
rate, actuator delay, joint order with the URDF's names; ``dominic_newton.export.policy_manifest``). Each file is then
run in onnxruntime on random observations and compared with the Torch policy; the largest difference is printed.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import torch
import tyro


@dataclass(kw_only=True)
class ExportArgs:
    """Export the skills of a DOMiNiC checkpoint to ONNX."""

    run: tyro.conf.Positional[str]
    """A run directory (its best feasible iterate, checkpoints/best_feasible.pt, or its last where it saved none) or
    a checkpoint file."""
    last: bool = False
    """Export a run directory's last iterate (checkpoints/latest.pt), not its best feasible one."""
    out: str | None = None
    """Output directory (default: <run-dir>/export)."""
    check_samples: int = 1024
    """Random observations each exported skill is checked on against Torch (>= 1)."""


def main(args: ExportArgs) -> list[Path]:
    from dominic_newton.checkpoint import load_learner, run_output
    from dominic_newton.export import export_skills, onnx_max_error, run_env_cfg
    from dominic_newton.robot import Solo12

    if args.check_samples < 1:
        raise ValueError(f"--check-samples: got {args.check_samples}, allowed: an integer >= 1")
    try:
        path, which = run_output(args.run, last=args.last)
        ckpt, algo = load_learner(path)
    except (FileNotFoundError, ValueError) as err:
        raise ValueError(f"RUN: {err}") from None
    ckpt_path, cfg = ckpt.path, ckpt.cfg
    print(f"{ckpt_path}: {which}, iteration {ckpt.iteration}", flush=True)
    run_dir = ckpt_path.parent.parent if ckpt_path.parent.name == "checkpoints" else ckpt_path.parent
    out = Path(args.out) if args.out else run_dir / "export"
    env_cfg = run_env_cfg(cfg)
    source = dict(checkpoint=str(ckpt_path), phase=algo.phase, features=cfg.env.features)
    written = export_skills(algo, env_cfg, Solo12(env_cfg.robot), out, source=source)
    # observations of the training distribution's scale: the normaliser's mean and std, widened
    g = torch.Generator().manual_seed(0)
    std = algo.normalizer.var.sqrt().cpu() + 1.0
    obs = algo.normalizer.mean.cpu() + 2.0 * std * torch.randn(args.check_samples, algo.num_obs, generator=g)
    for z in range(algo.num_skills):
        err = onnx_max_error(written[z], algo, z, obs)
        print(f"skill {z}: {written[z]}  max |onnx - torch| = {err:.2e} over {args.check_samples} observations")
    print(f"wrote {written[-1]}")
    return written


if __name__ == "__main__":
    try:
        main(tyro.cli(ExportArgs))
    except ValueError as err:
        print(f"export_skills.py: error: {err}", file=sys.stderr)
        sys.exit(2)

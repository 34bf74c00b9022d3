"""Trained skills for a robot controller: one ONNX file per skill and ``policy.json`` with what the controller needs.

Each ``skill_<z>.onnx`` maps the raw observation ``obs [B, 171]`` (B a dynamic batch axis, float32) to the action
``actions [B, 12]``: the mean of pi^z(a | s), with the learner's observation normaliser and skill z's fixed hidden-unit
masks baked in (a masked unit's outgoing weights are zeroed, which is exactly the product with its 0/1 mask).
``policy.json`` (see :func:`policy_manifest`) describes how to build the observation, how an action becomes joint
torques, and the timing. ``pip install -e ".[export]"`` brings onnx and onnxruntime.

The environment configuration of a run is the one saved with it (``TrainCfg.env``, :func:`run_env_cfg`), as
``examples/play_skills.py`` evaluates it.
"""

from __future__ import annotations

import json
import logging
import math
import warnings
from pathlib import Path

import torch
from torch import nn

from dominic_newton.kernels.height_scan import OFF_TERRAIN_HEIGHT, SCAN_POINTS_PER_SIDE, SCAN_SPACING, scan_offsets
from dominic_newton.kernels.observations import OBS_DIM, OBS_SLICES

__all__ = ["SkillPolicy", "export_skills", "onnx_max_error", "policy_manifest", "run_env_cfg"]

MANIFEST_VERSION = 1
INPUT_NAME = "obs"
OUTPUT_NAME = "actions"

# what each observation block is, and which LocalNavEnvCfg noise half-width it carried in training
_OBS_DOC = {
    "base_lin_vel": ("base linear velocity, base frame", "m/s", "noise_lin_vel"),
    "base_ang_vel": ("base angular velocity, base frame", "rad/s", "noise_ang_vel"),
    "joint_pos": ("joint angles minus the default angles, joint order", "rad", "noise_joint_pos"),
    "joint_vel": ("joint velocities, joint order", "rad/s", "noise_joint_vel"),
    "projected_gravity": ("unit gravity direction (0, 0, -1) of the world in the base frame", "1", "noise_gravity"),
    "height_scan": ("terrain height minus base height at the scan points (see height_scan)", "m", "noise_heights"),
    "last_actions": ("the previous policy step's actions after the action clip", "1", None),
    "target_pos": ("target position minus base position, base yaw frame (heading only)", "m", "noise_command"),
    "yaw_error": ("wrap_to_pi(target yaw - base yaw)", "rad", "noise_command"),
    "remaining_time": ("(T - t) / T, t the policy steps since the episode start, T the episode length", "1", None),
}


def run_env_cfg(cfg):
    """The ``LocalNavEnvCfg`` of a training run: the one saved in its ``TrainCfg`` (as play_skills evaluates it)."""
    return cfg.env


class SkillPolicy(nn.Module):
    """Skill z's deterministic policy on raw observations: obs [B, D] -> actions [B, A] (CPU, float32).

    y = clip((obs - mean) / (std + eps), -c, c)             (the learner's normaliser)
    h_1 = elu(y W_1 + b_1),  h_{l+1} = elu(h_l (m^z_l * W_{l+1}) + b_{l+1}),  a = h_L (m^z_L * W_out) + b_out

    with m^z_l skill z's 0/1 mask of hidden layer l folded into the rows of the next layer's weights (the same as
    masking the activations, since elu(x) * 0 contributes nothing either way).
    """

    def __init__(self, algo, skill: int):
        super().__init__()
        if not 0 <= skill < algo.num_skills:
            raise ValueError(f"skill={skill}: allowed 0 .. {algo.num_skills - 1}")
        norm = algo.normalizer
        self.register_buffer("obs_mean", norm.mean.detach().float().cpu().clone())
        self.register_buffer("obs_scale", (norm.var.sqrt() + norm.eps).detach().float().cpu().clone())
        self.obs_clip = float(norm.clip)
        mlp = algo.nets.policy.mean_net
        masks = [m[skill, 0].detach().float().cpu() for m in mlp.masks()]
        layers = []
        for i, (w, b) in enumerate(zip(mlp.weights, mlp.biases, strict=True)):
            w = w[0].detach().float().cpu()  # [in, out] of head 0
            if i > 0:
                w = masks[i - 1][:, None] * w
            linear = nn.Linear(w.shape[0], w.shape[1])
            with torch.no_grad():
                linear.weight.copy_(w.T)
                linear.bias.copy_(b[0].detach().float().cpu())
            layers.append(linear)
        self.layers = nn.ModuleList(layers)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        x = ((obs - self.obs_mean) / self.obs_scale).clamp(-self.obs_clip, self.obs_clip)
        for layer in self.layers[:-1]:
            x = nn.functional.elu(layer(x))
        return self.layers[-1](x)


def policy_manifest(env_cfg, robot, *, num_skills: int, files: list[str], source: dict) -> dict:
    """Everything a controller needs besides the networks (JSON-ready).

    Args:
        env_cfg: the run's ``LocalNavEnvCfg`` (observation, timing, clips).
        robot: the ``Solo12`` (joint names from its URDF, default pose, PD gains, clamps, delay).
        num_skills: number of skills; files: the ONNX file of each skill, in skill order.
        source: where the skills come from (checkpoint path, iteration, phase), copied as is.
    """
    rc = env_cfg.robot
    urdf_joints = [j.name for j in robot.urdf.robot.joints if j.type == "revolute"]  # checked against ours there
    obs = []
    for name, (start, end) in OBS_SLICES.items():
        what, unit, noise = _OBS_DOC[name]
        obs.append(
            dict(
                name=name,
                start=start,
                end=end,
                scale=1.0,
                unit=unit,
                description=what,
                training_noise=getattr(env_cfg, noise) if noise and env_cfg.observation_noise else 0.0,
            )
        )
    n, s, mid = SCAN_POINTS_PER_SIDE, SCAN_SPACING, (SCAN_POINTS_PER_SIDE - 1) // 2  # the env's grid
    return dict(
        version=MANIFEST_VERSION,
        skills=[dict(skill=z, file=f) for z, f in enumerate(files)],
        num_skills=num_skills,
        onnx=dict(
            input=INPUT_NAME,
            output=OUTPUT_NAME,
            input_shape=["batch", OBS_DIM],
            output_shape=["batch", len(robot.joint_names)],
            note="raw observation in, action out: the observation normaliser and the skill's masks are inside",
        ),
        observation=dict(
            dim=OBS_DIM,
            layout=obs,
            clip=env_cfg.obs_clip,
            note="obs = clip(scale * value, -clip, clip) per entry; scales are 1 (the network normalises)",
        ),
        height_scan=dict(
            points_per_side=n,
            spacing=s,
            offsets_base_yaw_frame=scan_offsets().tolist(),
            order=f"point k = {n} i + j sits at x = (i - {mid}) {s} m forward, y = (j - {mid}) {s} m left of the base, "
            "rotated by the base yaw only",
            value="height of the terrain's top surface below the point minus the base height [m]",
            off_terrain_value=OFF_TERRAIN_HEIGHT,
        ),
        action=dict(
            dim=len(robot.joint_names),
            clip=env_cfg.action_clip,
            scale=rc.action_scale,
            target="q_target = clamp(default + scale * clip(action, -clip, clip), -target_clamp, target_clamp)",
            non_finite="an action entry that is not finite is replaced by 0 (the default angle)",
        ),
        joints=[
            dict(name=n, urdf_joint=n, default=q0, target_clamp=lim)
            for n, q0, lim in zip(robot.joint_names, robot.default_q, robot.target_clamp, strict=True)
        ],
        urdf=dict(file="example-robot-data: robots/solo_description/robots/solo12.urdf", revolute_joints=urdf_joints),
        pd=dict(
            kp=rc.kp,
            kd=rc.kd,
            torque_limit=rc.torque_limit,
            law="tau = clamp(kp (q_target - q) - kd qd, -torque_limit, torque_limit), every physics step",
        ),
        timing=dict(
            control_rate_hz=1.0 / env_cfg.step_dt,
            policy_dt=env_cfg.step_dt,
            physics_dt=env_cfg.sim_dt,
            decimation=env_cfg.decimation,
            actuator_delay_s=rc.actuator_delay_substeps * env_cfg.sim_dt,
            actuator_delay_physics_steps=rc.actuator_delay_substeps,
            episode_length_s=env_cfg.episode_length_s,
            episode_length_steps=env_cfg.max_episode_length,
        ),
        task=dict(
            target_height=env_cfg.target_height,
            reach_radius=env_cfg.reach_radius,
            features=env_cfg.features,
        ),
        source=source,
    )


ONNX_REGISTRATION_LOGGER = "torch.onnx._internal.exporter._registration"
"""The logger of torch's ONNX exporter that notes each operator registry it skips (torchvision's, when absent)."""


def export_skills(algo, env_cfg, robot, out_dir: str | Path, *, source: dict) -> list[Path]:
    """Write ``skill_<z>.onnx`` for every skill and ``policy.json`` into ``out_dir``; returns the written paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files, written = [], []
    example = torch.zeros(2, OBS_DIM)
    # the ONNX exporter logs, once per export, that it skips torchvision's operators where torchvision is not
    # installed: these policies use none of them
    logging.getLogger(ONNX_REGISTRATION_LOGGER).setLevel(logging.ERROR)
    for z in range(algo.num_skills):
        policy = SkillPolicy(algo, z).eval()
        path = out / f"skill_{z}.onnx"
        with warnings.catch_warnings():  # torch.export's own deprecation notices, nothing about this model
            warnings.filterwarnings("ignore", category=FutureWarning, message=".*LeafSpec.*")
            torch.onnx.export(
                policy,
                (example,),
                str(path),
                input_names=[INPUT_NAME],
                output_names=[OUTPUT_NAME],
                dynamic_shapes={"obs": {0: torch.export.Dim("batch")}},
                dynamo=True,
                external_data=False,
                verbose=False,
            )
        files.append(path.name)
        written.append(path)
    manifest = policy_manifest(env_cfg, robot, num_skills=algo.num_skills, files=files, source=source)
    path = out / "policy.json"
    path.write_text(json.dumps(manifest, indent=2, allow_nan=False))
    written.append(path)
    return written


def onnx_max_error(path: str | Path, algo, skill: int, obs: torch.Tensor) -> float:
    """max |ONNX(obs) - mean of the learner's pi^z(. | obs)| over a batch of raw observations obs [B, D] (onnxruntime,
    CPU); inf where either output is not finite."""
    import onnxruntime as ort

    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    (onnx_actions,) = session.run([OUTPUT_NAME], {INPUT_NAME: obs.float().cpu().numpy()})
    skills = torch.full((obs.shape[0],), skill, dtype=torch.long, device=algo.device)
    ref = algo.act_inference(obs.to(algo.device), skills).cpu()
    d = (torch.from_numpy(onnx_actions) - ref).abs()
    return float(d.max()) if bool(torch.isfinite(d).all()) else math.inf

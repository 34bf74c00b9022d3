"""ONNX export of the skills (``dominic_newton.export``, ``examples/export_skills.py``): onnxruntime against Torch."""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import onnxruntime as ort
import pytest
import torch

from dominic_newton.env import LocalNavEnvCfg
from dominic_newton.export import export_skills, policy_manifest
from dominic_newton.kernels.observations import OBS_DIM
from dominic_newton.robot import Solo12

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def learner():
    """A 2-skill learner built in-process, with a normaliser that has seen data and O(1) actions."""
    from dominic_newton.algo.ppo import DominicPPO
    from dominic_newton.presets import smoke_cfg
    from dominic_newton.train_cfg import DominicCfg, NetworkCfg

    cfg = smoke_cfg()
    sizes = SimpleNamespace(
        num_obs=OBS_DIM, num_actions=12, num_reward_groups=3, feature_dim=3, num_envs=1, device=torch.device("cpu")
    )
    algo = DominicPPO.for_env(
        sizes,
        dominic=DominicCfg(num_skills=2, mask_keep_prob=0.7),
        ppo=cfg.ppo,
        network=NetworkCfg(hidden=(64, 32)),
        num_steps=1,
    )
    g = torch.Generator().manual_seed(1)
    algo.normalizer.update(3.0 * torch.randn(500, OBS_DIM, generator=g) + torch.linspace(-2, 2, OBS_DIM))
    with torch.no_grad():
        algo.nets.policy.mean_net.weights[-1].mul_(100.0)  # the init's output gain 0.01 would hide errors
    return algo


def _torch_actions(algo, obs, skill):
    with torch.no_grad():
        z = torch.full((obs.shape[0],), skill, dtype=torch.long)
        return algo.act_inference(obs, z).numpy()


def test_each_exported_skill_matches_the_torch_policy(learner, tmp_path):
    written = export_skills(learner, LocalNavEnvCfg(), Solo12(), tmp_path, source={})
    assert [p.name for p in written] == ["skill_0.onnx", "skill_1.onnx", "policy.json"]
    g = torch.Generator().manual_seed(2)
    # a dynamic batch axis; observations well inside and far outside the normaliser's range (its clip at 10 std)
    batches = [torch.randn(1, OBS_DIM, generator=g), 40.0 * torch.randn(257, OBS_DIM, generator=g)]
    outputs = []
    for z in range(2):
        session = ort.InferenceSession(str(written[z]), providers=["CPUExecutionProvider"])
        assert [i.name for i in session.get_inputs()] == ["obs"] and [o.name for o in session.get_outputs()] == [
            "actions"
        ]
        for obs in batches:
            (actions,) = session.run(["actions"], {"obs": obs.numpy()})
            assert actions.shape == (obs.shape[0], 12) and actions.dtype == np.float32
            np.testing.assert_array_less(np.abs(actions - _torch_actions(learner, obs, z)), 1e-5)
        outputs.append(actions)
    # the masks are in: the skills act differently on the same observations, by far more than the tolerance
    assert np.abs(outputs[0] - outputs[1]).max() > 1e-2
    assert np.abs(outputs[0]).max() > 0.1


def test_policy_json_holds_what_a_controller_needs(tmp_path):
    robot = Solo12()
    m = policy_manifest(LocalNavEnvCfg(), robot, num_skills=2, files=["a.onnx", "b.onnx"], source={"x": 1})
    json.dumps(m, allow_nan=False)
    layout = m["observation"]["layout"]
    assert layout[0]["start"] == 0 and layout[-1]["end"] == 171
    assert all(a["end"] == b["start"] for a, b in zip(layout[:-1], layout[1:], strict=True))
    assert [e["name"] for e in layout][:3] == ["base_lin_vel", "base_ang_vel", "joint_pos"]
    assert all(e["scale"] == 1.0 for e in layout) and m["observation"]["clip"] == 100.0
    assert len(m["height_scan"]["offsets_base_yaw_frame"]) == 121
    np.testing.assert_allclose(m["height_scan"]["offsets_base_yaw_frame"][12], [-0.4, -0.4], atol=1e-6)
    assert m["action"]["scale"] == 0.25
    assert m["pd"]["kp"] == 2.5 and m["pd"]["kd"] == 0.1 and m["pd"]["torque_limit"] == 2.5
    assert m["timing"]["control_rate_hz"] == pytest.approx(50.0)
    assert m["timing"]["actuator_delay_s"] == pytest.approx(0.015)
    names = [j["name"] for j in m["joints"]]
    assert names == m["urdf"]["revolute_joints"]  # the URDF's own joint order and names
    assert names[:3] == ["FL_HAA", "FL_HFE", "FL_KFE"] and names[-1] == "HR_KFE"
    defaults = {j["name"]: j["default"] for j in m["joints"]}
    assert defaults["FL_HFE"] == pytest.approx(math.pi / 4) and defaults["HR_KFE"] == pytest.approx(math.pi / 2)
    assert defaults["HL_HFE"] == pytest.approx(-math.pi / 4) and defaults["FR_HAA"] == 0.0


def test_export_skills_script_on_a_smoke_run(smoke_run, tmp_path):
    out = tmp_path / "exported"
    script = ROOT / "examples" / "export_skills.py"
    res = subprocess.run(
        [sys.executable, str(script), str(smoke_run), "--out", str(out)], capture_output=True, text=True, timeout=600
    )
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    # the first line says which iterate of the run it took (its 2 diversity iterations are fewer than the feasible
    # window: the last); then one line per skill and the manifest, and no library's notes on either stream
    lines = res.stdout.splitlines()
    assert "the run's last iterate" in lines[0] and lines[0].startswith(str(smoke_run))
    assert all(line.startswith(("skill ", "wrote ")) for line in lines[1:]), lines
    assert "torchvision" not in res.stdout + res.stderr and not res.stderr.strip(), res.stderr[-2000:]
    errors = [float(e) for e in re.findall(r"max \|onnx - torch\| = (\S+)", res.stdout)]
    assert len(errors) == 2 and max(errors) < 1e-5
    manifest = json.loads((out / "policy.json").read_text())
    assert [s["file"] for s in manifest["skills"]] == ["skill_0.onnx", "skill_1.onnx"]
    assert manifest["source"]["checkpoint"].endswith("latest.pt")
    bad = subprocess.run(
        [sys.executable, str(script), str(tmp_path / "nothing")], capture_output=True, text=True, timeout=600
    )
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "RUN: no checkpoint at" in bad.stderr

"""LocalNavEnv on Warp's CPU device: the real Newton simulation, small world counts, shared session envs."""

import dataclasses
import math

import newton
import numpy as np
import pytest
import torch
import warp as wp

from dominic_newton.config import changed_fixed_fields
from dominic_newton.env import LocalNavEnv, LocalNavEnvCfg, kernel_params
from dominic_newton.kernels import control as kcontrol
from dominic_newton.kernels import observations as kobs
from dominic_newton.kernels import resets as kresets
from dominic_newton.kernels import rewards as krewards
from dominic_newton.kernels.observations import OBS_DIM, OBS_SLICES
from dominic_newton.robot import Solo12Cfg
from dominic_newton.sim_cfg import SimCfg


def yaw_of(q):
    x, y, z, w = q.unbind(-1)
    return torch.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def test_api_shapes_and_layout(flat_env):
    env = flat_env
    obs = env.reset()
    assert (env.num_obs, env.num_actions, env.num_reward_groups, env.feature_dim) == (171, 12, 3, 3)
    assert env.max_episode_length == 300 and env.step_dt == pytest.approx(0.02)
    assert env.reward_group_names == ("task", "regularizer", "style")
    assert obs.shape == (8, OBS_DIM) == (8, 3 + 3 + 12 + 12 + 3 + 121 + 12 + 4 + 1)
    widths = [b - a for a, b in OBS_SLICES.values()]
    assert widths == [3, 3, 12, 12, 3, 121, 12, 3, 1, 1] and sum(widths) == 171
    actions = torch.linspace(-0.5, 0.5, 12).repeat(8, 1)
    obs, rew, dones, info = env.step(actions)
    assert rew.shape == (8, 3) and dones.shape == (8,) and dones.dtype == torch.bool
    assert info["features"].shape == (8, 3) and info["time_outs"].shape == (8,)
    assert set(info["reward_terms"]) == set(env.reward_term_names) and len(env.reward_term_names) == 11
    assert env.body_q.shape == (8, len(env.body_names), 7) and "base_link" in env.body_names


def test_observation_matches_the_state_without_noise(flat_env):
    env = flat_env
    env.reset()
    actions = torch.rand(8, 12) - 0.5
    obs, *_ = env.step(actions)
    sl = {k: slice(*v) for k, v in OBS_SLICES.items()}
    q = env.base_quat_w
    # previous actions, joint angles relative to the default pose, remaining time
    torch.testing.assert_close(obs[:, sl["last_actions"]], actions)
    q0 = torch.tensor(env.robot.default_q)
    torch.testing.assert_close(obs[:, sl["joint_pos"]], env.joint_pos - q0, atol=1e-6, rtol=0)
    torch.testing.assert_close(obs[:, sl["remaining_time"]].squeeze(1), (300 - env.episode_step.float()) / 300)
    # projected gravity is the world's -z in the base frame: unit length, mostly -z for a standing robot
    g = obs[:, sl["projected_gravity"]]
    torch.testing.assert_close(g.norm(dim=1), torch.ones(8), atol=1e-5, rtol=0)
    # target in the base yaw frame has the planar distance of the world vector, yaw error wraps to [-pi, pi]
    d_w = env.target_pos_w - env.base_pos_w
    x_b = obs[:, sl["target_pos"]]
    torch.testing.assert_close(x_b[:, :2].norm(dim=1), d_w[:, :2].norm(dim=1), atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(x_b[:, 2], d_w[:, 2], atol=1e-5, rtol=0)
    yaw = yaw_of(q)
    err = torch.atan2(torch.sin(env.target_yaw - yaw), torch.cos(env.target_yaw - yaw))
    torch.testing.assert_close(obs[:, sl["yaw_error"]].squeeze(1), err, atol=1e-5, rtol=0)
    # on flat ground the scan reads minus the base height everywhere
    h = obs[:, sl["height_scan"]]
    torch.testing.assert_close(h, -env.base_pos_w[:, 2:3].expand_as(h), atol=1e-5, rtol=0)


def test_noise_is_bounded_and_fresh_every_step(boxes_env):
    env = boxes_env
    env.reset()
    a = torch.zeros(8, 12)
    o1, *_ = env.step(a)
    sl = slice(*OBS_SLICES["remaining_time"])
    assert torch.isfinite(o1).all() and o1.abs().max() <= 100.0
    # the remaining time is noise free; joint velocities carry U[-0.5, 0.5] noise that changes every step
    assert ((o1[:, sl] * 300).round() == (300 - env.episode_step).unsqueeze(1).float()).all()
    o2 = env.step(a)[0]
    assert not torch.equal(o1[:, 18:30], o2[:, 18:30])


def test_standing_in_the_default_pose_on_flat_ground_for_one_second(flat_env):
    env = flat_env
    n = env.num_envs
    yaw = torch.linspace(-3, 3, n)
    pos = torch.zeros(n, 3)
    pos[:, 0] = torch.arange(n) * 0.0
    pos[:, 2] = 0.4
    target = torch.tensor([[3.0, 0.0, 0.25]]).repeat(n, 1)
    env.reset_to(pos, yaw, target, torch.zeros(n))
    done_any = torch.zeros(n, dtype=torch.bool)
    for _ in range(50):  # 1 s at 50 Hz
        _, rew, dones, info = env.step(torch.zeros(n, 12))
        done_any |= dones
    assert not done_any.any()
    z = env.base_pos_w[:, 2]
    assert (z > 0.15).all() and (z < 0.35).all(), z
    # upright: projected gravity close to -z
    up = torch.stack([yaw_of(env.base_quat_w), z], 1)
    assert torch.isfinite(up).all()
    x, y, zq, w = env.base_quat_w.unbind(-1)
    tilt_cos = 1 - 2 * (x * x + y * y)  # cos of the angle between body z and world z
    assert (tilt_cos > math.cos(math.radians(20))).all()
    # heading kept: no spinning in place
    dyaw = torch.atan2(torch.sin(yaw_of(env.base_quat_w) - yaw), torch.cos(yaw_of(env.base_quat_w) - yaw))
    assert dyaw.abs().max() < 0.3
    # feet carry the weight: the foot-force term is active, non-foot contacts are not
    assert (info["reward_terms"]["contact"] == 1.0).all()
    assert (rew[:, 1] >= 0).all() and (rew[:, 1] <= 1).all()


def test_upside_down_robot_terminates(flat_env):
    env = flat_env
    n = env.num_envs
    pos = torch.zeros(n, 3)
    pos[:, 2] = 0.4
    env.reset_to(pos, torch.zeros(n), torch.tensor([[2.0, 0.0, 0.25]]).repeat(n, 1), torch.zeros(n))
    flip = torch.zeros(n, dtype=torch.bool)
    flip[:3] = True
    # roll the first three robots by pi about x: (x, y, z, w) = (1, 0, 0, 0)
    env.base_quat_w[flip] = torch.tensor([1.0, 0.0, 0.0, 0.0])
    env.sim.refresh_kinematics(wp.from_torch(flip))
    ended = torch.zeros(n, dtype=torch.bool)
    for _ in range(50):
        _, _, dones, info = env.step(torch.zeros(n, 12))
        ended |= dones & ~info["time_outs"]
    assert ended[:3].all() and not ended[3:].any()


def test_masked_reset_leaves_other_worlds_untouched(boxes_env):
    env = boxes_env
    env.reset()
    for _ in range(3):
        env.step(torch.rand(8, 12) - 0.5)
    joint_q = env.sim.state_0.joint_q.numpy().reshape(8, -1).copy()
    joint_qd = env.sim.state_0.joint_qd.numpy().reshape(8, -1).copy()
    body_q = env.body_q.clone()
    target = env.target_pos_w.clone()
    step = env.episode_step.clone()
    mask = torch.zeros(8, dtype=torch.bool)
    mask[[1, 4, 6]] = True
    with wp.ScopedDevice("cpu"):
        env._launch_reset(wp.from_torch(mask), salt=99, random_start=False)
    jq = env.sim.state_0.joint_q.numpy().reshape(8, -1)
    jqd = env.sim.state_0.joint_qd.numpy().reshape(8, -1)
    keep = ~mask.numpy()
    np.testing.assert_array_equal(jq[keep], joint_q[keep])
    np.testing.assert_array_equal(jqd[keep], joint_qd[keep])
    assert torch.equal(env.body_q[~mask], body_q[~mask]) and torch.equal(env.target_pos_w[~mask], target[~mask])
    assert torch.equal(env.episode_step[~mask], step[~mask])
    # the reset worlds: clock at 0, spawned 0.4 m above the terrain, target 1-4 m away, kinematics refreshed
    assert (env.episode_step[mask] == 0).all()
    assert not np.allclose(jq[mask.numpy()], joint_q[mask.numpy()])
    base = env.base_pos_w[mask]
    ground = torch.tensor(env.terrain.height_at(base[:, :2].numpy()), dtype=torch.float32)
    torch.testing.assert_close(base[:, 2], ground + 0.4, atol=1e-4, rtol=0)
    d = (env.target_pos_w[mask] - base)[:, :2].norm(dim=1)
    assert ((d >= 1.0 - 1e-4) & (d <= 4.0 + 1e-4)).all()
    torch.testing.assert_close(env.body_q[mask, 0, :3], env.base_pos_w[mask], atol=1e-5, rtol=0)


def test_every_episode_ends_by_time_out_after_300_steps(flat_env):
    env = flat_env
    n = env.num_envs
    pos = torch.zeros(n, 3)
    pos[:, 2] = 0.4
    env.reset_to(pos, torch.zeros(n), torch.tensor([[2.0, 0.0, 0.25]]).repeat(n, 1), torch.zeros(n))
    first_done = torch.full((n,), -1)
    task = torch.zeros(n, 300)
    for t in range(300):
        _, rew, dones, info = env.step(torch.zeros(n, 12))
        task[:, t] = rew[:, 0]
        first_done[(first_done < 0) & dones] = t
    assert (first_done == 299).all() and info["time_outs"].all()
    assert (env.episode_step == 0).all()  # every world was reset and starts again
    # the task reward is paid only during the last second (steps 251..300)
    assert (task[:, :250] == 0).all() and (task[:, 250:] > 0).all()


def test_rollout_on_boxes_stays_finite(boxes_env):
    env = boxes_env
    obs = env.reset()
    gen = torch.Generator().manual_seed(0)
    for _ in range(60):
        obs, rew, dones, info = env.step(torch.randn(8, 12, generator=gen))
        for x in (obs, rew, info["features"], *info["reward_terms"].values()):
            assert torch.isfinite(x).all()
    assert (rew[:, 1:] >= 0).all() and (rew[:, 1:] <= 1).all() and (rew[:, 0] >= 0).all()
    assert torch.isfinite(env.body_q).all()


def test_nonfinite_worlds_are_reset_and_reported(boxes_env):
    env = boxes_env
    env.reset()
    env.step(torch.zeros(8, 12))
    qd = env.sim.state_0.joint_qd
    bad = torch.zeros(8, dtype=torch.bool)
    bad[[0, 5]] = True
    wp.to_torch(qd).view(8, -1)[bad, 8] = float("nan")
    obs, rew, dones, info = env.step(torch.zeros(8, 12))
    assert torch.equal(info["nonfinite"], bad) and dones[bad].all()
    assert torch.isfinite(obs).all() and torch.isfinite(rew).all() and torch.isfinite(info["features"]).all()
    assert (rew[bad] == 0).all() and (env.episode_step[bad] == 0).all()
    for _ in range(5):
        obs, rew, dones, info = env.step(torch.zeros(8, 12))
        assert torch.isfinite(obs).all() and not info["nonfinite"].any()


@pytest.mark.parametrize(
    ("overrides", "flag"),
    [
        ({"num_envs": 0}, "--env.num-envs: got 0,"),
        ({"num_envs": -3}, "--env.num-envs: got -3,"),
        ({"terrain": "lava"}, "--env.terrain: got 'lava', allowed: one of 'dominic', 'flat'"),
        ({"features": "colour"}, "--env.features: got 'colour'"),
        ({"decimation": 3}, "--env.decimation: got 3, allowed: an even integer"),
        ({"sim_dt": -0.01}, "--env.sim-dt: got -0.01, allowed: a number in [0.0001, 0.02]"),
        ({"friction_range": (1.5, 0.5)}, "--env.friction-range: got [1.5, 0.5], allowed: two numbers LO HI"),
        ({"sigma_torque": 0.0}, "--env.sigma-torque: got 0.0, allowed: a number in (1e-06, 1e+09]"),
        ({"terrain": "barrier", "spawn_xy": 2.5}, "--env.spawn-xy: got 2.5, allowed: < 2.1213"),
        ({"robot": Solo12Cfg(actuator_delay_substeps=6)}, "--env.decimation: got 4, allowed: >= --env.robot.actuator"),
    ],
)
def test_bad_config_names_the_flag(overrides, flag):
    with pytest.raises(ValueError) as err:
        LocalNavEnvCfg(**overrides)
    assert str(err.value).startswith(flag) and "\n" not in str(err.value), str(err.value)


def test_missing_urdf_and_bad_device_fail_clearly():
    with pytest.raises(ValueError, match="--env.robot.urdf: got '/nonexistent/solo12.urdf'"):
        Solo12Cfg(urdf="/nonexistent/solo12.urdf")
    for gap in (0.0, -0.01, 0.5, float("nan"), "0.02"):
        with pytest.raises(ValueError, match=r"--env.sim.contact-gap: .*\(0, 0.2\]"):
            SimCfg(contact_gap=gap)
    with pytest.raises(ValueError, match=r"--device: got 'tpu:0', allowed: 'cpu', 'cuda' or 'cuda:N'"):
        LocalNavEnv(LocalNavEnvCfg(num_envs=1, terrain="flat"), device="tpu:0")


def test_set_cfg_retunes_a_built_env_and_refuses_what_is_built_in(boxes_env, retuned_step):
    """A new sigma and clip take effect from the next step (the parameter structs in device memory, the same path a
    recorded CUDA graph reads: tests/test_cuda.py); a FIXED field is refused and the env keeps its config."""
    env = boxes_env
    (obs0, info0), (obs1, info1) = retuned_step(env)
    t0, t1 = info0["reward_terms"], info1["reward_terms"]
    # same physics: r = exp(-(x / sigma)^2), so doubling sigma takes the fourth root of the term
    torch.testing.assert_close(t1["torque"], t0["torque"] ** 0.25, rtol=1e-5, atol=1e-6)
    assert ((t1["torque"] - t0["torque"]).abs() > 1e-4).all()  # far beyond the tolerance: the change is seen
    for name in env.reward_term_names:
        if name != "torque":
            assert torch.equal(t1[name], t0[name]), name
    # every entry but the remaining time (in [0, 1], never clipped) is clipped to the new obs_clip
    assert obs0[:, :-1].abs().max() > 0.5 and obs1[:, :-1].abs().max() <= 0.5
    torch.testing.assert_close(obs1[:, :-1], obs0[:, :-1].clamp(-0.5, 0.5), rtol=0, atol=0)
    cfg = env.cfg
    for change, flag in (
        (dict(decimation=6), "--env.decimation: got 6, allowed: 4 on a built env"),
        (dict(terrain="flat"), "--env.terrain: got 'flat', allowed: 'boxes' on a built env"),
        (dict(sim=dataclasses.replace(cfg.sim, contact_gap=0.03)), "--env.sim.contact-gap: got 0.03, allowed"),
    ):
        with pytest.raises(ValueError) as err:
            env.set_cfg(dataclasses.replace(cfg, **change))
        assert str(err.value).startswith(flag), str(err.value)
        assert env.cfg is cfg
    with pytest.raises(dataclasses.FrozenInstanceError):
        env.cfg.sigma_torque = 1.0


PARAM_STRUCTS = {
    "_reward_params": krewards.RewardParams,
    "_reset_params": kresets.ResetParams,
    "_obs_params": kobs.ObsParams,
    "_control_params": kcontrol.ControlParams,
}


def device_params(env) -> dict[str, dict[str, float]]:
    """The parameter structs as the kernels read them: struct name -> field -> value."""
    out = {}
    for attr, struct in PARAM_STRUCTS.items():
        record = getattr(env, attr).numpy()[0]
        out[struct.key] = {name: record[name].item() for name in struct.vars}
    return out


def test_every_parameter_struct_field_is_filled_from_the_config(boxes_env):
    """Each field of the four parameter structs is written (none left at 0) and one with a config field of its name
    holds that field's value; a config retuned in every such field that a built env may change reaches the device
    through set_cfg, and the old one comes back the same way."""
    env, cfg0 = boxes_env, boxes_env.cfg
    sources = (cfg0, cfg0.robot)
    names = [n for struct in PARAM_STRUCTS.values() for n in struct.vars]
    same_named = {n: c for n in names for c in sources if hasattr(c, n)}  # field -> the config that has it
    # every number moves to 3/4 of itself, within its bounds, and a 0 to 0.03 (the default joint_vel_noise); the
    # switch of the same name (curriculum) stays
    moved = {n: 0.75 * getattr(c, n) or 0.03 for n, c in same_named.items() if isinstance(getattr(c, n), float)}
    env_changes = {n: v for n, v in moved.items() if same_named[n] is cfg0}
    robot_changes = {n: v for n, v in moved.items() if same_named[n] is cfg0.robot}
    candidate = dataclasses.replace(cfg0, **env_changes, robot=dataclasses.replace(cfg0.robot, **robot_changes))
    fixed = {flag.split(".")[-1].replace("-", "_") for flag, _, _ in changed_fixed_fields(cfg0, candidate, "env.")}
    assert fixed == {"spawn_xy"}  # built into the terrain: it keeps its value
    env_changes.pop("spawn_xy")
    retuned = dataclasses.replace(cfg0, **env_changes, robot=dataclasses.replace(cfg0.robot, **robot_changes))
    assert len(moved) >= 30 and set(same_named) - set(moved) == {"curriculum"}

    before = device_params(env)
    try:
        env.set_cfg(retuned)
        after = device_params(env)
        for struct, fields in after.items():
            for name, value in fields.items():
                assert value != 0, f"{struct}.{name} is 0"
                if name in same_named:
                    source = retuned if same_named[name] is cfg0 else retuned.robot
                    assert value == np.float32(getattr(source, name)), f"{struct}.{name}"
                    assert (value != before[struct][name]) == (name in moved and name != "spawn_xy"), name
        env.set_cfg(dataclasses.replace(retuned, observation_noise=False))  # the noise switched off, nothing else
        quiet = device_params(env)["ObsParams"]
        assert quiet == {n: 0.0 if n.startswith("noise_") else v for n, v in after["ObsParams"].items()}
    finally:
        env.set_cfg(cfg0)
    assert device_params(env) == before


def test_kernel_params_refuses_a_field_it_cannot_fill():
    cfg = LocalNavEnvCfg(num_envs=1)
    with pytest.raises(TypeError, match=r"^RewardParams\.action_rate_scale: 0 of the configs have a field"):
        kernel_params(krewards.RewardParams, cfg)  # the derived values are missing
    with pytest.raises(TypeError, match=r"^ObsParams\.noise_lin_vel: 2 of the configs have a field"):
        kernel_params(kobs.ObsParams, cfg, cfg)
    with pytest.raises(TypeError, match=r"^ObsParams: has no fields \['noise_typo'\]"):
        kernel_params(kobs.ObsParams, cfg, noise_typo=0.0)
    with pytest.raises(TypeError, match=r"^ControlParams\.delay_substeps \(int32\): got True"):
        kernel_params(kcontrol.ControlParams, cfg, cfg.robot, delay_substeps=True)
    with pytest.raises(TypeError, match=r"^ControlParams\.kp \(float32\): got 'stiff'"):
        kernel_params(kcontrol.ControlParams, cfg, cfg.robot, delay_substeps=3, kp="stiff")
    params = kernel_params(kcontrol.ControlParams, cfg, cfg.robot, delay_substeps=3)
    assert (params.kp, params.action_clip, params.delay_substeps) == (np.float32(cfg.robot.kp), cfg.action_clip, 3)


def test_contact_gap_reaches_every_collider_and_the_terrain(flat_env):
    """SimCfg.contact_gap is the detection gap of the robot's colliders and of the terrain mesh (not Newton's
    0.1 m default), so the speculative contacts stay near the surfaces."""
    gaps = flat_env.sim.model.shape_gap.numpy()
    colliding = flat_env.sim.model.shape_flags.numpy() & int(newton.ShapeFlags.COLLIDE_SHAPES) != 0
    assert colliding.sum() == flat_env.num_envs * len(flat_env.sim.robot_shape_labels) + 1
    np.testing.assert_allclose(gaps[colliding], flat_env.cfg.sim.contact_gap)


def test_state_dict_round_trip_replays_bit_for_bit(boxes_env):
    env = boxes_env
    env.reset()
    gen = torch.Generator().manual_seed(3)
    actions = [torch.randn(8, 12, generator=gen) for _ in range(12)]
    for a in actions[:4]:
        env.step(a)
    saved = env.state_dict()

    def replay():
        out = []
        for a in actions[4:]:
            obs, rew, dones, info = env.step(a)
            out.append(torch.cat([obs, rew, dones[:, None].float(), info["features"]], 1))
        return torch.stack(out)

    first = replay()
    obs = env.load_state_dict(saved)
    torch.testing.assert_close(obs, saved["obs"], rtol=0, atol=0)
    second = replay()
    assert torch.equal(first, second)
    with pytest.raises(ValueError, match="num_envs"):
        env.load_state_dict({**saved, "num_envs": 9})


def test_lower_legs_carry_the_parallel_axis_inertia_of_leg_and_foot(flat_env):
    """Newton 1.8 merges the fixed foot into the lower leg with the foot's inertia shifted to the knee (2.99e-4 kg m^2);
    the simulated model has the parallel-axis value about the merged centre of mass (1.49e-4), from the URDF here."""
    import numpy as np

    m1, c1 = 0.03070001, np.array([0.0, 0.00787644, -0.08928215])  # solo12.urdf: FL_LOWER_LEG
    i1 = np.array([[1.2024e-4, 0.0, 0.0], [0.0, 1.2029e-4, 3.05e-6], [0.0, 3.05e-6, 2.16e-6]])
    m2, c2, i2 = 0.00693606, np.array([0.0, 0.008, -0.16 + 0.00035767]), np.diag([5.7e-7, 8.4e-7, 5.3e-7])  # FL_FOOT
    c = (m1 * c1 + m2 * c2) / (m1 + m2)
    shift = lambda m, d: m * (d @ d * np.eye(3) - np.outer(d, d))  # noqa: E731
    expected = i1 + shift(m1, c1 - c) + i2 + shift(m2, c2 - c)
    sim = flat_env.sim
    inertia = sim.model.body_inertia.numpy()
    body = sim.body_names.index("FL_LOWER_LEG")
    np.testing.assert_allclose(inertia[body], expected, rtol=1e-4, atol=1e-10)
    np.testing.assert_allclose(sim.model.body_com.numpy()[body], c, atol=1e-6)
    np.testing.assert_allclose(sim.model.body_mass.numpy()[body], m1 + m2, rtol=1e-6)

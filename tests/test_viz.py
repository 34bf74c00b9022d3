"""Viz without the simulator: recordings read back, the figure and the training logger's metrics; viz only draws."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

from dominic_newton.robot import find_solo12_urdf
from dominic_newton.terrains import build_terrain, make_terrain_cfg
from dominic_newton.viz import plot, recording
from dominic_newton.viz.colors import SKILL_COLORS_HEX, skill_color_rgb

LINKS = [f"{leg}_{part}" for leg in ("FL", "FR", "HL", "HR") for part in ("SHOULDER", "UPPER_LEG", "LOWER_LEG")]
BODIES_MERGED_FEET = ["solo/base_link", *[f"solo/{n}" for n in LINKS]]  # feet merged into the shanks
BODIES_ALL = ["solo/base_link", *[f"solo/{leg}_{p}" for leg in ("FL", "FR", "HL", "HR")
                                  for p in ("SHOULDER", "UPPER_LEG", "LOWER_LEG", "FOOT")]]  # fmt: skip


def _arc_trajectories(num_skills: int, num_seeds: int, num_steps: int):
    """Paths from (-2, 0) to (2, 0) bulging sideways by a skill-dependent amount, yaw along the path."""
    s = np.linspace(0.0, 1.0, num_steps)
    xy = np.zeros((num_skills, num_seeds, num_steps, 2))
    for z in range(num_skills):
        for e in range(num_seeds):
            bulge = (z - (num_skills - 1) / 2) * 0.6 + 0.05 * e
            xy[z, e, :, 0] = -2.0 + 4.0 * s
            xy[z, e, :, 1] = bulge * np.sin(np.pi * s)
    d = np.gradient(xy, axis=2)
    yaw = np.arctan2(d[..., 1], d[..., 0])
    return xy, yaw


def _read_rrd(path: Path) -> dict[str, list]:
    """Entity path -> list of record batches of the first recording in an .rrd."""
    from rerun.chunk import RrdReader

    out: dict[str, list] = {}
    for chunk in RrdReader(path).stream().to_chunks():
        out.setdefault(chunk.entity_path, []).append(chunk.to_record_batch())
    return out


def _column(batches: list, name: str) -> list:
    values = []
    for rb in batches:
        if name in rb.schema.names:
            values.extend(rb.column(name).to_pylist())
    return values


def _rerun_cli() -> list[str]:
    exe = Path(sys.executable).with_name("rerun")
    if exe.exists():
        return [str(exe)]
    if shutil.which("rerun"):
        return ["rerun"]
    return [sys.executable, "-m", "rerun"]


def test_viz_never_imports_the_env_the_simulator_or_the_evaluation():
    """Viz draws what it is given: importing every module of it loads no env, no Newton / Warp and no evaluation."""
    modules = ("colors", "curves", "plot", "recording", "training")
    code = (
        "import sys\n"
        + "".join(f"import dominic_newton.viz.{m}\n" for m in modules)
        + "print(sorted(m for m in sys.modules if m.split('.')[0] in ('newton', 'warp') or m in "
        "('dominic_newton.env', 'dominic_newton.evaluation', 'dominic_newton.sim')))"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "[]"


def test_palette_has_distinct_colours():
    assert len(SKILL_COLORS_HEX) >= 8
    assert len({skill_color_rgb(k) for k in range(8)}) == 8
    assert skill_color_rgb(len(SKILL_COLORS_HEX)) == skill_color_rgb(0)
    with pytest.raises(ValueError, match="skill"):
        skill_color_rgb(-1)


def test_recording_headless_verifies_and_holds_entities(tmp_path):
    num_skills, num_seeds, num_steps, dt = 4, 2, 60, 0.02
    xy, yaw = _arc_trajectories(num_skills, num_seeds, num_steps)
    terrain = build_terrain(make_terrain_cfg("eval_box"))  # the 1.4 m x 1.4 m x 0.2 m box at the origin
    visuals = recording.load_robot_visuals(find_solo12_urdf(), BODIES_MERGED_FEET)

    path = tmp_path / "eval.rrd"
    blueprint = recording.make_blueprint(group_names=("task", "regularizer", "style"))
    rec = recording.open_recording(path, mode="save", blueprint=blueprint)
    recording.log_terrain(rec, terrain.vertices, terrain.faces, boxes=terrain.boxes)
    recording.log_skill_trajectories(
        rec, xy, yaw, dt=dt, z=np.full(xy.shape[:3], 0.3), targets=np.tile([2.0, 0.0], (num_skills, num_seeds, 1))
    )
    recording.log_skill_series(rec, {"target_distance": np.linalg.norm(xy - [2.0, 0.0], axis=-1).mean(1)}, dt=dt)
    body_q = np.zeros((num_steps, num_seeds, len(BODIES_MERGED_FEET), 7), dtype=np.float32)
    body_q[..., 6] = 1.0
    for z in range(num_skills):
        body_q[..., :2] = np.swapaxes(xy[z], 0, 1)[:, :, None, :]
        recording.log_robot_meshes(rec, visuals, skill=z)
        recording.log_robot_trajectory(rec, visuals, body_q, dt=dt, skill=z)
    recording.log_training_metrics(rec, 3, {"returns/task": 1.5, "fps": float("nan")})
    recording.close_recording(rec)

    res = subprocess.run([*_rerun_cli(), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr + res.stdout

    data = _read_rrd(path)
    assert "/world/terrain" in data and "/world/boxes" in data and "/topdown/targets" in data
    outline = np.asarray(_column(data["/topdown/boxes"], "LineStrips2D:strips")[0][0])
    np.testing.assert_allclose(outline, [[-0.7, 0.7], [0.7, 0.7], [0.7, -0.7], [-0.7, -0.7], [-0.7, 0.7]], atol=1e-6)
    for z in range(num_skills):
        strips = _column(data[f"/topdown/skills/skill_{z}/path"], "LineStrips2D:strips")
        assert len(strips) == 1 and len(strips[0]) == num_seeds  # one strip per seed, one entity per skill
        # Stored as (x, -y) so that +y points up in Rerun's 2D view.
        np.testing.assert_allclose(np.asarray(strips[0][1]), xy[z, 1] * [1.0, -1.0], atol=1e-6)
        colors = _column(data[f"/topdown/skills/skill_{z}/path"], "LineStrips2D:colors")
        r, g, b = skill_color_rgb(z)
        assert colors[0] == [(r << 24) | (g << 16) | (b << 8) | 255]
        assert f"/topdown/skills/skill_{z}/yaw" in data
        for link in LINKS + ["base_link", "FL_FOOT"]:
            assert f"/world/robots/skill_{z}/{link}" in data, link
        poses = _column(data[f"/world/robots/skill_{z}/base_link"], "InstancePoses3D:translations")
        assert len(poses) == num_steps and len(poses[0]) == num_seeds
        np.testing.assert_allclose(np.asarray(poses[-1])[:, :2], xy[z, :, -1], atol=1e-6)
    vertices = np.asarray(_column(data["/world/terrain"], "Mesh3D:vertex_positions")[0])
    np.testing.assert_allclose(vertices, terrain.vertices, atol=1e-6)
    assert _column(data["/training/returns/task"], "Scalars:scalars") == [[1.5]]
    assert "/training/fps" not in data  # non-finite values are skipped

    from rerun.chunk import RrdReader

    assert len(RrdReader(path).blueprints()) == 1


def test_robot_visuals_merge_fixed_links_through_joint_origin():
    urdf = find_solo12_urdf()
    merged = {v.name: v for v in recording.load_robot_visuals(urdf, BODIES_MERGED_FEET)}
    separate = {v.name: v for v in recording.load_robot_visuals(urdf, BODIES_ALL)}
    assert set(merged) == set(separate) == {"base_link", *LINKS, "FL_FOOT", "FR_FOOT", "HL_FOOT", "HR_FOOT"}
    assert merged["FL_FOOT"].body_index == BODIES_MERGED_FEET.index("solo/FL_LOWER_LEG")
    assert separate["FL_FOOT"].body_index == BODIES_ALL.index("solo/FL_FOOT")
    # solo12.urdf: joint FL_ANKLE (fixed) places FL_FOOT at xyz (0, 0.008, -0.16) in FL_LOWER_LEG.
    np.testing.assert_allclose(
        merged["FL_FOOT"].vertices, separate["FL_FOOT"].vertices + np.array([0.0, 0.008, -0.16]), atol=1e-6
    )
    # FL_SHOULDER's visual origin is xyz (0.0195, 0, 0): the mesh is shifted by it in the body frame.
    raw = trimesh.load(
        str(urdf.parents[1] / "meshes" / "stl" / "solo12" / "solo12_hip_fe_fl.stl"), force="mesh"
    ).vertices
    np.testing.assert_allclose(separate["FL_SHOULDER"].vertices.mean(0), raw.mean(0) + [0.0195, 0, 0], atol=1e-5)
    n = merged["base_link"].normals
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-5)
    with pytest.raises(ValueError, match="body_names"):
        recording.load_robot_visuals(urdf, ["nothing"])


def test_open_recording_rejects_bad_mode(tmp_path):
    with pytest.raises(ValueError, match="mode"):
        recording.open_recording(tmp_path / "x.rrd", mode="browser")
    with pytest.raises(ValueError, match="topdown_bounds"):
        recording.make_blueprint(group_names=("task",), topdown_bounds=((1.0, -1.0), (0.0, 1.0)))


def test_trajectory_shape_errors(tmp_path):
    rec = recording.open_recording(tmp_path / "x.rrd")
    with pytest.raises(ValueError, match="yaw"):
        recording.log_skill_trajectories(rec, np.zeros((2, 1, 5, 2)), np.zeros((2, 1, 4)), dt=0.02)
    with pytest.raises(ValueError, match="boxes"):
        recording.log_terrain(rec, np.zeros((3, 3)), np.array([[0, 1, 2]]), boxes=np.zeros((1, 4)))
    with pytest.raises(ValueError, match="boxes"):
        plot.plot_skill_trajectories(np.zeros((1, 1, 3, 2)), np.zeros((1, 1, 3)), boxes=np.zeros((1, 5)))
    with pytest.raises(ValueError, match="faces"):
        recording.log_terrain(rec, np.zeros((3, 3)), np.array([[0, 1, 3]]))
    recording.close_recording(rec)


def test_plot_one_line_per_skill_and_seed(tmp_path):
    import matplotlib.image as mpimg
    from matplotlib.quiver import Quiver

    num_skills, num_seeds = 8, 3
    xy, yaw = _arc_trajectories(num_skills, num_seeds, 100)
    path = tmp_path / "skills.png"
    fig = plot.plot_skill_trajectories(
        xy, yaw, targets=np.tile([2.0, 0.0], (num_skills, num_seeds, 1)), boxes=[[0, 0, 0.1, 1.4, 1.4, 0.2]], path=path
    )
    ax = fig.axes[0]
    assert len(ax.lines) == num_skills * num_seeds
    assert sum(isinstance(c, Quiver) for c in ax.collections) == num_skills * num_seeds
    from matplotlib.colors import to_hex

    assert [to_hex(line.get_color()) for line in ax.lines[::num_seeds]] == list(SKILL_COLORS_HEX[:num_skills])
    assert len(ax.patches) == 1  # the box
    img = mpimg.imread(path)
    assert img.shape[:2] == (600, 600)
    with pytest.raises(ValueError, match="yaw"):
        plot.plot_skill_trajectories(xy, yaw[:, :, :-1])


def test_flatten_metrics():
    import torch

    from dominic_newton.viz.training import flatten_metrics, make_training_logger

    got = flatten_metrics(
        {"fps": 10, "sigma_mu": torch.tensor([0.1, 0.2, 0.3]), "loss": {"sf": np.float32(2.0)}, "phase": "expert"},
        ("task", "regularizer", "style"),
    )
    assert got == pytest.approx({"fps": 10.0, "sigma_mu/task": 0.1, "sigma_mu/regularizer": 0.2,
                                 "sigma_mu/style": 0.3, "loss/sf": 2.0})  # fmt: skip
    assert make_training_logger("/nonexistent", "none", 5) is None
    with pytest.raises(ValueError, match="mode"):
        make_training_logger("/tmp", "browser", 5)


def test_log_robot_poses_one_instant(tmp_path):
    visuals = recording.load_robot_visuals(find_solo12_urdf(), BODIES_MERGED_FEET)
    body_q = np.zeros((len(BODIES_MERGED_FEET), 7), dtype=np.float32)
    body_q[:, :3] = np.arange(len(BODIES_MERGED_FEET))[:, None] * [1.0, 2.0, 3.0]
    body_q[:, 6] = 1.0
    path = tmp_path / "robot.rrd"
    rec = recording.open_recording(path)
    recording.log_robot_meshes(rec, visuals, skill=1)
    recording.log_robot(rec, visuals, body_q, skill=1, time=0.5)
    with pytest.raises(ValueError, match="body_q"):
        recording.log_robot(rec, visuals, body_q[:3], skill=1)
    recording.close_recording(rec)
    data = _read_rrd(path)
    lower = BODIES_MERGED_FEET.index("solo/HR_LOWER_LEG")
    for link in ("HR_LOWER_LEG", "HR_FOOT"):  # the foot rides on its shank's transform
        poses = _column(data[f"/world/robots/skill_1/{link}"], "InstancePoses3D:translations")
        np.testing.assert_allclose(poses, [[body_q[lower, :3]]])
        assert [t.total_seconds() for t in _column(data[f"/world/robots/skill_1/{link}"], "time")] == [0.5]

"""Rerun recordings of skills: a top-down 2D view, the robot in 3D, and time series.

Every function takes NumPy arrays already on the host; nothing here knows Newton, Warp or Torch. ``rerun`` is
imported inside the functions, so importing this module costs nothing and works where rerun is not installed.

Entity layout (what :func:`make_blueprint` shows and the tests check):

- ``topdown/terrain``: the terrain's xy footprint; ``topdown/boxes``: box outlines; ``topdown/targets``.
- ``topdown/skills/skill_{z}/path``: one line strip per seed of skill z; ``.../yaw``: yaw arrows along it;
  ``.../base``: the base position over time.
- ``world/terrain``: the terrain mesh; ``world/boxes``: box wireframes; ``world/skills/skill_{z}/path``: 3D paths;
  ``world/robots/skill_{z}/{link}``: the Solo12 visual meshes of skill z, one instance per seed, posed from body
  transforms over time.
- ``series/{quantity}/skill_{z}``: per-skill time series (seed mean): target distance, base speed, reward groups.
- ``training/{metric}``: training curves on the ``iteration`` timeline.

Rerun's 2D views draw +y downwards (image convention). The top-down view stores ``(x, -y)`` so that the world's
+y axis points up on screen, as in the paper's figure; the 3D view uses world coordinates unchanged.
"""

from __future__ import annotations

import os
import sys
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dominic_newton.terrains.geometry import as_boxes, box_footprints

from .colors import skill_color_rgb

APPLICATION_ID: str = "dominic_newton"
"""Rerun application id of every recording this package writes (the viewer keys blueprints by it)."""

VIZ_MODES: tuple[str, ...] = ("save", "spawn", "web")
"""``save``: write the .rrd only (headless); ``spawn``: also stream to a native viewer; ``web``: also serve the
web viewer on localhost."""

TIME_TIMELINE = "time"
"""Timeline of rollouts: seconds since the episode start."""
ITERATION_TIMELINE = "iteration"
"""Timeline of training: learner iterations."""


def _screen(xy: np.ndarray) -> np.ndarray:
    """World xy [..., 2] -> top-down view coordinates (x, -y) (see the module docstring)."""
    out = np.array(xy, dtype=np.float32, copy=True)
    out[..., 1] *= -1.0
    return out


def skill_entity(z: int) -> str:
    """Entity name of skill z (``skill_{z}``)."""
    return f"skill_{z}"


# --------------------------------------------------------------------------------------------------------------
# Recording and blueprint
# --------------------------------------------------------------------------------------------------------------


TRAINING_PANELS: tuple[tuple[str, str], ...] = (
    ("mean_return", "Episode return per group"),
    ("constraint", "Constraint vbar / (alpha v*)"),
    ("sigma_mu", "sigma(mu) per group"),
    ("reward_terms", "Reward terms (mean per step)"),
    ("eval", "Evaluation on the box"),
    ("losses", "Losses"),
)
"""Training-tab panels: (entity under ``training/``, title); diversity and throughput panels are added to them."""


def make_blueprint(
    *,
    group_names: Sequence[str],
    training: bool = False,
    topdown_bounds: tuple[tuple[float, float], tuple[float, float]] | None = None,
):
    """The default layout: top-down view | (3D view over time series); with ``training`` a tab of training curves.

    Args:
        group_names: reward groups (the env's ``reward_group_names``), one time-series tab each.
        training: add a tab with the ``training/**`` curves.
        topdown_bounds: ((xmin, xmax), (ymin, ymax)) the top-down view frames at first (m, world frame); None
            frames everything (the whole terrain).
    """
    import rerun.blueprint as rrb

    bounds = None
    if topdown_bounds is not None:
        (x0, x1), (y0, y1) = topdown_bounds
        if not (x0 < x1 and y0 < y1):
            raise ValueError(f"topdown_bounds must be ((xmin, xmax), (ymin, ymax)), min < max; got {topdown_bounds}")
        bounds = rrb.VisualBounds2D(x_range=[x0, x1], y_range=[-y1, -y0])  # screen y = -world y

    series = rrb.Tabs(
        rrb.TimeSeriesView(origin="series/target_distance", name="Distance to target [m]"),
        rrb.TimeSeriesView(origin="series/base_speed", name="Base speed [m/s]"),
        *[rrb.TimeSeriesView(origin=f"series/reward_{g}", name=f"Reward: {g}") for g in group_names],
    )
    skills = rrb.Horizontal(
        rrb.Spatial2DView(origin="topdown", name="Top-down (x right, y up)", visual_bounds=bounds),
        rrb.Vertical(rrb.Spatial3DView(origin="world", name="3D"), series, row_shares=[3, 2]),
        column_shares=[1, 1],
        name="Skills",
    )
    if not training:
        return rrb.Blueprint(skills, collapse_panels=True)
    curves = rrb.Grid(
        *[rrb.TimeSeriesView(origin=f"training/{o}", name=n) for o, n in TRAINING_PANELS],
        rrb.TimeSeriesView(
            origin="training",
            contents=["training/diversity", "training/eval/diversity_mc_psi"],
            name="Diversity (psi)",
        ),
        rrb.TimeSeriesView(origin="training", contents=["training/env_steps_per_s"], name="Env steps / s"),
        name="Training",
    )
    return rrb.Blueprint(rrb.Tabs(skills, curves), collapse_panels=True)


def open_recording(
    path: str | Path,
    *,
    mode: str = "save",
    application_id: str = APPLICATION_ID,
    recording_id: str | None = None,
    blueprint=None,
    viewer_port: int = 9876,
    web_port: int = 9090,
    open_browser: bool = False,
):
    """A ``rerun.RecordingStream`` that writes ``path`` (.rrd) and, by mode, streams to a viewer.

    Args:
        path: the .rrd file to write (parents are created).
        mode: one of :data:`VIZ_MODES`.
        application_id: Rerun application id.
        recording_id: recording id (random when None).
        blueprint: default blueprint (:func:`make_blueprint`); None leaves the layout to the viewer.
        viewer_port: gRPC port of the native viewer (``spawn``) or of the served stream (``web``).
        web_port: HTTP port of the web viewer (``web``).
        open_browser: open a browser tab on the web viewer (``web``).
    """
    if mode not in VIZ_MODES:
        raise ValueError(f"mode must be one of {VIZ_MODES}, got {mode!r}")
    import rerun as rr

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream(application_id, recording_id=recording_id)
    sinks = [rr.FileSink(str(path))]
    if mode == "spawn":
        # The viewer binary of this environment, also when its bin/ is not on PATH (venv not activated).
        exe = Path(sys.executable).with_name("rerun")
        rr.spawn(port=viewer_port, connect=False, recording=rec, executable_path=str(exe) if exe.exists() else None)
        sinks.append(rr.GrpcSink(f"rerun+http://127.0.0.1:{viewer_port}/proxy"))
    elif mode == "web":
        sinks.append(rr.GrpcServerSink(port=viewer_port))
    rec.set_sinks(*sinks, default_blueprint=blueprint)
    if mode == "web":
        rr.serve_web_viewer(web_port=web_port, open_browser=open_browser, connect_to=_local_proxy(viewer_port))
        print(f"rerun: web viewer on http://localhost:{web_port} (stream {_local_proxy(viewer_port)})", flush=True)
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    return rec


def _local_proxy(port: int) -> str:
    return f"rerun+http://127.0.0.1:{port}/proxy"


def close_recording(rec) -> None:
    """Flush everything and close the sinks (the .rrd gets its footer); ``rec`` must not be used afterwards.

    A viewer that never came up (``spawn`` without a display) only costs a warning: the file is still complete.
    """
    try:
        rec.flush()
    except RuntimeError as err:
        warnings.warn(f"rerun: could not flush to every sink ({err}); the .rrd file is still written", stacklevel=2)
    rec.disconnect()


def _time_indexes(times: np.ndarray, iteration: int | None):
    import rerun as rr

    idx = [rr.TimeColumn(TIME_TIMELINE, duration=np.asarray(times, dtype=np.float64))]
    if iteration is not None:
        idx.append(rr.TimeColumn(ITERATION_TIMELINE, sequence=np.full(len(times), int(iteration), dtype=np.int64)))
    return idx


def _set_iteration(rec, iteration: int | None) -> bool:
    """Data logged once per evaluation is static without an iteration, else at that iteration and at time 0 (so
    that the ``time`` timeline shows the latest evaluation's paths too); :func:`_end_iteration` undoes the time."""
    if iteration is None:
        return True
    rec.set_time(ITERATION_TIMELINE, sequence=int(iteration))
    rec.set_time(TIME_TIMELINE, duration=0.0)
    return False


def _end_iteration(rec, iteration: int | None) -> None:
    if iteration is not None:
        rec.disable_timeline(TIME_TIMELINE)


# --------------------------------------------------------------------------------------------------------------
# Terrain, targets, trajectories, series
# --------------------------------------------------------------------------------------------------------------


def log_terrain(
    rec,
    mesh_vertices,
    faces,
    boxes=None,
    *,
    color: tuple[int, int, int] = (150, 150, 140),
) -> None:
    """Log the static terrain: the mesh in 3D, its footprint and boxes top-down.

    Args:
        rec: the recording.
        mesh_vertices: [V, 3] (m), world frame.
        faces: [F, 3] vertex indices (int).
        boxes: obstacles [K, 7] (cx, cy, cz, sx, sy, sz, yaw) as ``Terrain.boxes`` (or [K, 6], yaw 0); None for none.
        color: terrain colour (8-bit RGB).
    """
    import rerun as rr

    v = np.asarray(mesh_vertices, dtype=np.float32)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"mesh_vertices must have shape [V, 3], got {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3 or (f.size and (f.min() < 0 or f.max() >= len(v))):
        raise ValueError(f"faces must have shape [F, 3] with indices in [0, {len(v)}), got shape {f.shape}")
    normals = _vertex_normals(v, f)
    rec.log(
        "world/terrain",
        rr.Mesh3D(
            vertex_positions=v, triangle_indices=f.astype(np.uint32), vertex_normals=normals, albedo_factor=color
        ),
        static=True,
    )
    lo, hi = v[:, :2].min(axis=0), v[:, :2].max(axis=0)
    center = _screen(0.5 * (lo + hi))
    rec.log(
        "topdown/terrain",
        rr.Boxes2D(centers=[center], sizes=[hi - lo], colors=[(200, 200, 200)], draw_order=0.0),
        static=True,
    )
    if boxes is not None and len(as_boxes(boxes)):
        corners = box_footprints(boxes)
        strips = [_screen(np.concatenate([c, c[:1]])) for c in corners]  # closed outlines
        rec.log(
            "topdown/boxes",
            rr.LineStrips2D(strips, colors=[(0, 0, 0)], radii=0.03, draw_order=1.0),
            static=True,
        )
        b = as_boxes(boxes)
        rec.log(
            "world/boxes",
            rr.Boxes3D(
                centers=b[:, :3],
                sizes=b[:, 3:6],
                rotation_axis_angles=[rr.RotationAxisAngle(axis=(0, 0, 1), radians=y) for y in b[:, 6]],
                colors=[(40, 40, 40)],
                fill_mode=rr.components.FillMode.MajorWireframe,
            ),
            static=True,
        )


def _vertex_normals(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals [V, 3] of a triangle mesh."""
    n = np.zeros_like(v, dtype=np.float64)
    if len(f):
        tri = v[f].astype(np.float64)
        fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        for k in range(3):
            np.add.at(n, f[:, k], fn)
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    n = np.where(norm > 0, n / np.maximum(norm, 1e-12), np.array([0.0, 0.0, 1.0]))
    return n.astype(np.float32)


def log_targets(rec, targets, *, iteration: int | None = None, radius: float = 0.1) -> None:
    """Log targets [K, 2] or [K, 3] (m) as black circles top-down and points in 3D (static without iteration)."""
    import rerun as rr

    t = np.asarray(targets, dtype=np.float64).reshape(-1, np.shape(targets)[-1])
    if t.shape[1] not in (2, 3):
        raise ValueError(f"targets must have shape [..., 2] or [..., 3], got {np.shape(targets)}")
    static = _set_iteration(rec, iteration)
    t = np.unique(np.round(t, 6), axis=0)
    rec.log(
        "topdown/targets",
        rr.Points2D(_screen(t[:, :2]), radii=radius, colors=[(0, 0, 0)], draw_order=5.0),
        static=static,
    )
    t3 = t if t.shape[1] == 3 else np.concatenate([t, np.zeros((len(t), 1))], axis=1)
    rec.log("world/targets", rr.Points3D(t3, radii=radius, colors=[(0, 0, 0)]), static=static)
    _end_iteration(rec, iteration)


def log_skill_trajectories(
    rec,
    xy,
    yaw,
    *,
    dt: float,
    z=None,
    targets=None,
    arrow_every: int = 15,
    arrow_length: float = 0.15,
    iteration: int | None = None,
) -> None:
    """Log every skill's base paths top-down (one line strip per seed, yaw arrows along it) and in 3D.

    Args:
        rec: the recording.
        xy: base positions [S, E, T, 2] (m).
        yaw: base yaw [S, E, T] (rad).
        dt: time between samples (s).
        z: base heights [S, E, T] (m) for the 3D paths; None draws them at z = 0.
        targets: [S, E, 2 or 3] or [K, 2 or 3] target positions (m), logged by :func:`log_targets`.
        arrow_every: one yaw arrow every this many steps (>= 1).
        arrow_length: yaw arrow length (m).
        iteration: training iteration the rollout belongs to; None logs the paths as static.
    """
    import rerun as rr

    xy = np.asarray(xy, dtype=np.float64)
    yaw = np.asarray(yaw, dtype=np.float64)
    if xy.ndim != 4 or xy.shape[-1] != 2:
        raise ValueError(f"xy must have shape [S, E, T, 2], got {xy.shape}")
    if yaw.shape != xy.shape[:3]:
        raise ValueError(f"yaw must have shape {xy.shape[:3]}, got {yaw.shape}")
    if z is not None and np.shape(z) != xy.shape[:3]:
        raise ValueError(f"z must have shape {xy.shape[:3]}, got {np.shape(z)}")
    if arrow_every < 1:
        raise ValueError(f"arrow_every must be >= 1, got {arrow_every}")
    if dt <= 0:
        raise ValueError(f"dt must be > 0, got {dt}")
    num_skills, num_seeds, num_steps = xy.shape[:3]
    height = np.zeros(xy.shape[:3]) if z is None else np.asarray(z, dtype=np.float64)
    times = np.arange(num_steps) * dt
    if targets is not None:
        log_targets(rec, targets, iteration=iteration)
    static = _set_iteration(rec, iteration)
    for s in range(num_skills):
        color = skill_color_rgb(s)
        name = skill_entity(s)
        base = f"topdown/skills/{name}"
        rec.log(
            f"{base}/path",
            rr.LineStrips2D(
                [_screen(xy[s, e]) for e in range(num_seeds)],
                colors=[color],
                radii=0.015,
                labels=[f"{name} seed {e}" for e in range(num_seeds)],
                show_labels=False,
                draw_order=2.0,
            ),
            static=static,
        )
        idx = np.arange(0, num_steps, arrow_every)
        origins = xy[s][:, idx].reshape(-1, 2)
        heading = yaw[s][:, idx].reshape(-1)
        vectors = arrow_length * np.stack([np.cos(heading), np.sin(heading)], axis=1)
        rec.log(
            f"{base}/yaw",
            rr.Arrows2D(origins=_screen(origins), vectors=_screen(vectors), colors=[color], radii=0.01, draw_order=3.0),
            static=static,
        )
        path3 = np.concatenate([xy[s], height[s][..., None]], axis=-1)
        rec.log(
            f"world/skills/{name}/path",
            rr.LineStrips3D(list(path3), colors=[color], radii=0.01),
            static=static,
        )
    _end_iteration(rec, iteration)
    for s in range(num_skills):
        color = skill_color_rgb(s)
        base = f"topdown/skills/{skill_entity(s)}"
        # The base position of every seed over time: [T * E] points partitioned into T rows of E.
        rec.send_columns(
            f"{base}/base",
            indexes=_time_indexes(times, iteration),
            columns=rr.Points2D.columns(
                positions=_screen(np.swapaxes(xy[s], 0, 1).reshape(-1, 2)),
                colors=np.tile(np.asarray(color, dtype=np.uint8), (num_steps * num_seeds, 1)),
                radii=np.full(num_steps * num_seeds, 0.06, dtype=np.float32),
            ).partition([num_seeds] * num_steps),
        )


def log_skill_series(rec, series: dict[str, np.ndarray], *, dt: float, iteration: int | None = None) -> None:
    """Log per-skill time series: ``series[name]`` is [S, T] (already reduced over seeds) -> ``series/{name}/skill_z``.

    Args:
        rec: the recording.
        series: name -> [S, T] values; names become entity parts (``target_distance``, ``reward_task``, ...).
        dt: time between samples (s).
        iteration: training iteration the rollout belongs to, or None.
    """
    import rerun as rr

    for name, values in series.items():
        v = np.asarray(values, dtype=np.float64)
        if v.ndim != 2:
            raise ValueError(f"series[{name!r}] must have shape [S, T], got {v.shape}")
        times = np.arange(v.shape[1]) * dt
        for s in range(v.shape[0]):
            entity = f"series/{name}/{skill_entity(s)}"
            rec.log(entity, rr.SeriesLines(colors=[skill_color_rgb(s)], names=[skill_entity(s)]), static=True)
            rec.send_columns(entity, indexes=_time_indexes(times, iteration), columns=rr.Scalars.columns(scalars=v[s]))


def log_training_metrics(rec, iteration: int, metrics: dict[str, float]) -> None:
    """Log scalar training metrics at ``iteration``: ``metrics[name]`` -> ``training/{name}``.

    Names may contain ``/`` to group curves (``returns/task``). Non-finite values are skipped; values must be
    Python or NumPy scalars (read once per iteration, never per step).
    """
    import rerun as rr

    rec.set_time(ITERATION_TIMELINE, sequence=int(iteration))
    for name, value in metrics.items():
        x = float(value)
        if np.isfinite(x):
            rec.log(f"training/{name.strip('/')}", rr.Scalars(x))


# --------------------------------------------------------------------------------------------------------------
# Robot
# --------------------------------------------------------------------------------------------------------------


@dataclass(kw_only=True)
class LinkVisual:
    """The visual mesh of one simulated body, in that body's frame."""

    body_index: int
    """Index of the body in ``body_q`` ([..., B, 7])."""
    name: str
    """URDF link name (entity name)."""
    vertices: np.ndarray
    """[V, 3] float32 (m), body frame."""
    faces: np.ndarray
    """[F, 3] uint32."""
    normals: np.ndarray
    """[V, 3] float32 unit vertex normals."""


def _origin(mat) -> np.ndarray:
    return np.eye(4) if mat is None else np.asarray(mat, dtype=np.float64)


def load_robot_visuals(urdf_path: str | Path, body_names: Sequence[str]) -> list[LinkVisual]:
    """Visual meshes of a URDF (loaded with yourdfpy and trimesh), attached to the simulated bodies.

    A body matches a URDF link by name (the part after the last ``/``, so Newton's ``solo/FL_FOOT`` matches
    ``FL_FOOT``). A link with no body (merged by a fixed joint) is attached to its nearest simulated ancestor
    through the fixed joint origins between them.

    Args:
        urdf_path: the URDF; ``package://`` mesh paths resolve against the directory that holds the package.
        body_names: names of the bodies in ``body_q``, in order.

    Returns:
        One :class:`LinkVisual` per URDF link that has visuals, meshes merged per link.
    """
    import trimesh
    import yourdfpy

    urdf_path = Path(urdf_path)
    share = _package_root(urdf_path)

    def resolve(fname: str) -> str:
        if fname.startswith("package://"):
            return str(share / fname[len("package://") :])
        if not os.path.isabs(fname):
            return str(urdf_path.parent / fname)
        return fname

    urdf = yourdfpy.URDF.load(str(urdf_path), load_meshes=False, build_scene_graph=False, filename_handler=resolve)
    body_of = {n.split("/")[-1]: i for i, n in enumerate(body_names)}
    parent_joint = {j.child: j for j in urdf.joint_map.values()}

    def attach(link: str) -> tuple[int, np.ndarray] | None:
        # Walk up through fixed joints: T_body_link = prod of joint origins.
        chain = np.eye(4)
        while link not in body_of:
            joint = parent_joint.get(link)
            if joint is None or joint.type != "fixed":
                return None
            chain = _origin(joint.origin) @ chain
            link = joint.parent
        return body_of[link], chain

    out = []
    for name, link in urdf.link_map.items():
        if not link.visuals:
            continue
        found = attach(name)
        if found is None:
            continue
        body_index, t_body_link = found
        verts, faces, offset = [], [], 0
        for visual in link.visuals:
            geom = visual.geometry
            if geom is None or geom.mesh is None:
                continue  # primitives are not used by Solo12's visuals
            mesh = trimesh.load(resolve(geom.mesh.filename), force="mesh")
            scale = 1.0 if geom.mesh.scale is None else np.asarray(geom.mesh.scale, dtype=np.float64)
            v = np.asarray(mesh.vertices, dtype=np.float64) * scale
            t = t_body_link @ _origin(visual.origin)
            v = v @ t[:3, :3].T + t[:3, 3]
            verts.append(v)
            faces.append(np.asarray(mesh.faces, dtype=np.int64) + offset)
            offset += len(v)
        if not verts:
            continue
        v = np.concatenate(verts).astype(np.float32)
        f = np.concatenate(faces).astype(np.uint32)
        out.append(LinkVisual(body_index=body_index, name=name, vertices=v, faces=f, normals=_vertex_normals(v, f)))
    if not out:
        raise ValueError(f"no URDF link of {urdf_path} matches any of body_names={list(body_names)}")
    return out


def _package_root(urdf_path: Path) -> Path:
    """Directory holding the ``example-robot-data`` package (…/share), for ``package://`` URIs."""
    parts = urdf_path.resolve().parts
    if "example-robot-data" in parts:
        return Path(*parts[: parts.index("example-robot-data")])
    return urdf_path.parent


def robot_entity(skill: int, link: str) -> str:
    """Entity of one link of skill ``skill``'s robots."""
    return f"world/robots/{skill_entity(skill)}/{link}"


def log_robot_meshes(rec, visuals: Sequence[LinkVisual], *, skill: int) -> None:
    """Log skill ``skill``'s link meshes once (static), coloured like the skill; :func:`log_robot` poses them."""
    import rerun as rr

    color = skill_color_rgb(skill)
    for lv in visuals:
        rec.log(
            robot_entity(skill, lv.name),
            rr.Mesh3D(
                vertex_positions=lv.vertices,
                triangle_indices=lv.faces,
                vertex_normals=lv.normals,
                albedo_factor=color,
            ),
            static=True,
        )


def _check_body_q(body_q, visuals: Sequence[LinkVisual]) -> np.ndarray:
    q = np.asarray(body_q, dtype=np.float32)
    if q.shape[-1] != 7:
        raise ValueError(f"body_q must end in 7 (px, py, pz, qx, qy, qz, qw), got shape {q.shape}")
    need = max(lv.body_index for lv in visuals) + 1
    if q.shape[-2] < need:
        raise ValueError(f"body_q has {q.shape[-2]} bodies, the visuals need {need}")
    return q


def log_robot(rec, visuals: Sequence[LinkVisual], body_q, *, skill: int = 0, time: float | None = None) -> None:
    """Pose skill ``skill``'s robots at one instant.

    Args:
        rec: the recording.
        visuals: from :func:`load_robot_visuals`.
        body_q: [B, 7] or [R, B, 7] world transforms (px, py, pz, qx, qy, qz, qw) of the bodies of R robots.
        skill: whose meshes (logged by :func:`log_robot_meshes`) to pose.
        time: seconds on the ``time`` timeline; None keeps the current time.
    """
    import rerun as rr

    q = _check_body_q(body_q, visuals)
    q = q.reshape(-1, q.shape[-2], 7)
    if time is not None:
        rec.set_time(TIME_TIMELINE, duration=float(time))
    for lv in visuals:
        pose = q[:, lv.body_index]
        rec.log(
            robot_entity(skill, lv.name),
            rr.InstancePoses3D(translations=pose[:, :3], quaternions=pose[:, 3:]),
        )


def log_robot_trajectory(
    rec, visuals: Sequence[LinkVisual], body_q, *, dt: float, skill: int = 0, iteration: int | None = None
) -> None:
    """Pose skill ``skill``'s R robots over T steps in one batch per link.

    Args:
        rec: the recording.
        visuals: from :func:`load_robot_visuals`.
        body_q: [T, R, B, 7] world transforms per step.
        dt: time between steps (s).
        skill: whose meshes to pose.
        iteration: training iteration, or None.
    """
    import rerun as rr

    q = _check_body_q(body_q, visuals)
    if q.ndim != 4:
        raise ValueError(f"body_q must have shape [T, R, B, 7], got {q.shape}")
    num_steps, num_robots = q.shape[:2]
    indexes = _time_indexes(np.arange(num_steps) * dt, iteration)
    for lv in visuals:
        pose = q[:, :, lv.body_index].reshape(-1, 7)
        rec.send_columns(
            robot_entity(skill, lv.name),
            indexes=indexes,
            columns=rr.InstancePoses3D.columns(translations=pose[:, :3], quaternions=pose[:, 3:]).partition(
                [num_robots] * num_steps
            ),
        )


# --------------------------------------------------------------------------------------------------------------
# Everything of one evaluation
# --------------------------------------------------------------------------------------------------------------


def log_skill_rollouts(
    rec,
    rollouts,
    *,
    group_names: Sequence[str],
    visuals: Sequence[LinkVisual] | None = None,
    iteration: int | None = None,
    arrow_every: int = 15,
    log_meshes: bool = True,
) -> None:
    """Log a :class:`~dominic_newton.evaluation.SkillRollouts`: paths and yaw arrows, series (seed means) and,
    with ``visuals`` and recorded ``body_q``, the posed robots of every skill.

    Args:
        rec: the recording.
        rollouts: the evaluation (host arrays [S, E, T, ...]).
        group_names: reward group names, one series each (``reward_{name}``).
        visuals: link meshes from :func:`load_robot_visuals`, or None for no 3D robot.
        iteration: training iteration (the training logger), or None (a one-off evaluation: static paths).
        arrow_every: one yaw arrow every this many steps.
        log_meshes: log the (static) link meshes too; pass False after the first evaluation of a recording.
    """
    r = rollouts
    if r.rewards.shape[-1] != len(group_names):
        raise ValueError(f"group_names has {len(group_names)} names, rewards have {r.rewards.shape[-1]} groups")
    log_skill_trajectories(
        rec, r.xy, r.yaw, dt=r.dt, z=r.z, targets=r.target_xy, arrow_every=arrow_every, iteration=iteration
    )
    series = {"target_distance": r.target_distance.mean(axis=1), "base_speed": r.base_speed.mean(axis=1)}
    for g, name in enumerate(group_names):
        series[f"reward_{name}"] = r.rewards[..., g].mean(axis=1)
    log_skill_series(rec, series, dt=r.dt, iteration=iteration)
    if visuals is not None and r.body_q is not None:
        for s in range(r.xy.shape[0]):
            if log_meshes:
                log_robot_meshes(rec, visuals, skill=s)
            # [E, T, B, 7] -> [T, E, B, 7]
            log_robot_trajectory(rec, visuals, np.swapaxes(r.body_q[s], 0, 1), dt=r.dt, skill=s, iteration=iteration)

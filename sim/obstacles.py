"""The obstacles the cameras see: a collision world for motion planning from depth alone.

A real robot plans its moves around what its depth cameras show, not around the simulator's
poses. `perceive(observation, robot, table_height)` turns an `Observation` (the four cameras'
depth, their calibration, the arm's joint angles and the gripper's opening) into `Obstacles`:

1. every pixel with depth is back-projected into the world (`sim.cameras.scene_points`);
2. points on the table's plane (within `table_margin` of its height) or outside `workspace` go;
3. the robot's own points go: those within `robot_margin` of its collision surfaces posed by
   forward kinematics at the observed joint state (`RobotSurface`, a self-filter);
4. what is left is voxelised (`voxel` m) and split into connected parts; the parts within
   `grasp_reach` of the grasp point that do not reach down to the table are on the hand (held, or
   caught on the fingers with the hand open: nothing floats): boxes in the hand's frame, one per
   `voxel` cell of that frame their points occupy;
5. every other occupied voxel column becomes a box from the table up to the highest point seen
   in it (the unseen underside of what the cameras see is taken as solid).

`sim.motion.MotionPlanner(world, perception=PerceptionConfig())` plans with these instead of the
simulator's objects; nothing here reads the world's truth.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.systems.framework import DiagramBuilder
from scipy import ndimage
from scipy.spatial import cKDTree

from sim.cameras import Observation, scene_points


@dataclass(frozen=True)
class PerceptionConfig:
    voxel: float = 0.015              # m: the grid of occupied space
    table_margin: float = 0.008       # m above the table's plane that is still the table
    robot_margin: float = 0.012       # m from the robot's surface that is still the robot
    robot_spacing: float = 0.006      # m between the samples of the robot's surface
    grasp_reach: float = 0.05         # m from the grasp point to a held part's nearest point
    lifted: float = 0.02              # m: a held part's lowest point is this far above the table
    min_points: int = 2               # points that make a voxel occupied
    workspace: tuple[tuple[float, float], tuple[float, float], tuple[float, float]] = (
        (-0.4, 1.2), (-0.9, 0.9), (0.0, 0.9))
    """x, y in the world; z above the table."""

    def __post_init__(self):
        for k in ("voxel", "robot_spacing", "grasp_reach"):
            if not getattr(self, k) > 0:
                raise ValueError(f"PerceptionConfig.{k} must be > 0, got {getattr(self, k)}")
        if self.min_points < 1:
            raise ValueError(f"PerceptionConfig.min_points must be >= 1, got {self.min_points}")


@dataclass(frozen=True)
class Obstacles:
    """Boxes fixed in the world and, when something is held, boxes on the hand."""

    centres: np.ndarray               # (N, 3) world centres of the column boxes
    sizes: np.ndarray                 # (N, 3) their full sizes (axis-aligned)
    held: tuple[tuple[np.ndarray, np.ndarray], ...] | None = None
    """The held object's boxes: (X_HB (4, 4) pose in panda_hand's frame, full size (3,)) each."""

    def __len__(self) -> int:
        return len(self.centres)


def _obj_triangles(path: Path) -> np.ndarray:
    """(T, 3, 3) triangles of an OBJ file (polygons fanned)."""
    verts, faces = [], []
    for line in path.read_text().splitlines():
        parts = line.split()
        if not parts:
            continue
        if parts[0] == "v":
            verts.append([float(x) for x in parts[1:4]])
        elif parts[0] == "f":
            idx = [int(p.split("/")[0]) for p in parts[1:]]
            idx = [i - 1 if i > 0 else len(verts) + i for i in idx]
            faces += [(idx[0], idx[k], idx[k + 1]) for k in range(1, len(idx) - 1)]
    v = np.asarray(verts, float)
    return v[np.asarray(faces, int)]


def _sample_surface(triangles: np.ndarray, spacing: float, rng: np.random.Generator) -> np.ndarray:
    """Points on the triangles about `spacing` apart (area-weighted), plus the vertices."""
    a, b, c = triangles[:, 0], triangles[:, 1], triangles[:, 2]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    n = int(np.ceil(area.sum() / spacing**2 * 2))
    pick = rng.choice(len(triangles), n, p=area / area.sum())
    u, v = rng.random((2, n))
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    pts = a[pick] + u[:, None] * (b - a)[pick] + v[:, None] * (c - a)[pick]
    return np.concatenate([pts, triangles.reshape(-1, 3)])


class RobotSurface:
    """Samples on the Panda's collision surfaces, per body; `points(q, opening)` poses them."""

    def __init__(self, urdf, base_height: float, spacing: float = PerceptionConfig.robot_spacing):
        builder = DiagramBuilder()
        self.plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
        panda = Parser(self.plant).AddModels(str(urdf))[0]
        self.plant.WeldFrames(self.plant.world_frame(), self.plant.GetFrameByName("panda_link0"),
                              RigidTransform([0, 0, base_height]))
        self.plant.Finalize()
        self.context = self.plant.CreateDefaultContext()
        inspector = scene_graph.model_inspector()
        rng = np.random.default_rng(0)
        self.samples: list[tuple[object, np.ndarray]] = []   # (body, (P, 3) points in the body frame)
        for body_index in self.plant.GetBodyIndices(panda):
            body = self.plant.get_body(body_index)
            pts = []
            for gid in self.plant.GetCollisionGeometriesForBody(body):
                shape = inspector.GetShape(gid)
                path = _mesh_path(shape)
                if path is None:
                    continue
                X_BG = inspector.GetPoseInFrame(gid)
                scale = float(getattr(shape, "scale", lambda: 1.0)())
                local = _sample_surface(_triangles(path) * scale, spacing, rng)
                pts.append(local @ X_BG.rotation().matrix().T + X_BG.translation())
            if pts:
                self.samples.append((body, np.concatenate(pts)))
        if not self.samples:
            raise ValueError(f"{urdf}: no collision meshes found on the robot")
        self._scene_graph = scene_graph   # keeps the inspector's geometry alive

    def points(self, q: np.ndarray, opening: float) -> np.ndarray:
        """World points (P, 3) on the robot's surface at arm angles `q` (7,) and finger `opening` (m)."""
        self.plant.SetPositions(self.context, np.concatenate([q, [opening / 2, opening / 2]]))
        out = []
        for body, local in self.samples:
            X = self.plant.EvalBodyPoseInWorld(self.context, body)
            out.append(local @ X.rotation().matrix().T + X.translation())
        return np.concatenate(out)

    def pose(self, q: np.ndarray, opening: float, body: str) -> RigidTransform:
        self.plant.SetPositions(self.context, np.concatenate([q, [opening / 2, opening / 2]]))
        return self.plant.GetBodyByName(body).EvalPoseInWorld(self.context)


def _mesh_path(shape) -> Path | None:
    for getter in ("source", "filename"):
        if hasattr(shape, getter):
            value = getattr(shape, getter)()
            path = Path(value.path() if hasattr(value, "path") else value)
            return path if path.suffix.lower() == ".obj" else None
    return None


@functools.lru_cache(maxsize=64)
def _triangles(path: Path) -> np.ndarray:
    return _obj_triangles(path)


@functools.lru_cache(maxsize=4)
def robot_surface(urdf: str, base_height: float, spacing: float = PerceptionConfig.robot_spacing) -> RobotSurface:
    """The `RobotSurface` of `urdf` (cached: building it parses the meshes)."""
    return RobotSurface(urdf, base_height, spacing)


def grasp_point(observation: Observation) -> np.ndarray:
    return np.asarray(observation.ee_pose, float)[:3, 3]


def perceive(observation: Observation, robot: RobotSurface, table_height: float,
             config: PerceptionConfig = PerceptionConfig()) -> Obstacles:
    """The obstacles in `observation` (see the module doc)."""
    c = config
    cams = list(observation.cameras.values())
    points, _ = scene_points([i.rgb for i in cams], [i.depth for i in cams], [i.K for i in cams],
                             [i.X_WC for i in cams])
    points = points.astype(float)
    (x0, x1), (y0, y1), (z0, z1) = c.workspace
    z = points[:, 2] - table_height
    keep = ((points[:, 0] >= x0) & (points[:, 0] <= x1) & (points[:, 1] >= y0) & (points[:, 1] <= y1)
            & (z > max(z0, c.table_margin)) & (z <= z1))
    points = points[keep]
    if len(points):
        near, _ = cKDTree(robot.points(observation.q, observation.gripper)).query(
            points, distance_upper_bound=c.robot_margin)
        points = points[~np.isfinite(near)]
    lo = np.array([x0, y0, table_height])
    cells = np.floor((points - lo) / c.voxel).astype(int)
    shape = np.ceil((np.array([x1, y1, table_height + z1]) - lo) / c.voxel).astype(int) + 1
    counts = np.zeros(shape, np.int32)
    np.add.at(counts, tuple(cells.T), 1)
    occupied = counts >= c.min_points
    labels, n = ndimage.label(occupied, structure=np.ones((3, 3, 3), bool))
    held_box = None
    if n:                                    # closed on it, or caught on the open fingers: it moves with the hand
        X_WH = robot.pose(observation.q, observation.gripper, "panda_hand").GetAsMatrix4()
        held_box = _held(points, cells, labels, grasp_point(observation), X_WH, table_height, c)
        if held_box is not None:
            held_labels, held_box = held_box
            occupied &= ~np.isin(labels, held_labels)
    ix, iy, iz = np.nonzero(occupied)
    if len(ix) == 0:
        return Obstacles(np.zeros((0, 3)), np.zeros((0, 3)), held_box)
    # the highest point seen in each occupied column (from the points, not the voxel's top)
    on = occupied[tuple(cells.T)]
    top = {}
    for (a, b), h in zip(map(tuple, cells[on][:, :2]), points[on][:, 2]):
        if h > top.get((a, b), -np.inf):
            top[(a, b)] = h
    cols = np.array(list(top.keys()), float)
    heights = np.array(list(top.values())) - table_height
    centres = np.column_stack([lo[0] + (cols[:, 0] + 0.5) * c.voxel, lo[1] + (cols[:, 1] + 0.5) * c.voxel,
                               table_height + heights / 2])
    sizes = np.column_stack([np.full(len(cols), c.voxel), np.full(len(cols), c.voxel), heights])
    return Obstacles(centres, sizes, held_box)


def _held(points, cells, labels, g, X_WH, table_height, c: PerceptionConfig):
    """(labels, boxes) of the parts held in the hand (grasp point `g`, hand pose `X_WH`), or None: every
    part with a point within `grasp_reach` of the grasp point whose lowest point is `lifted` above the
    table (the fingers' own margin can split one object into several parts). `boxes`: ((X_HB, size), ...)
    in the hand's frame, one per `voxel` cell of the hand's frame that the parts' points occupy, tight
    around its points: a long thing held askew (a broom) is its own shape, not one box around it."""
    labelled = labels[tuple(cells.T)]
    near = (labelled > 0) & (np.linalg.norm(points - g, axis=1) < c.grasp_reach)
    held = [label for label in np.unique(labelled[near])
            if points[labelled == label][:, 2].min() - table_height > c.lifted]
    if not held:
        return None
    part = points[np.isin(labelled, held)]
    X_HW = np.linalg.inv(X_WH)
    local = part @ X_HW[:3, :3].T + X_HW[:3, 3]
    keys = np.floor(local / c.voxel).astype(np.int64)
    _, which = np.unique(keys, axis=0, return_inverse=True)
    boxes = []
    for k in range(which.max() + 1):
        q = local[which.reshape(-1) == k]
        lo, hi = q.min(axis=0), q.max(axis=0)
        X_HB = np.eye(4)
        X_HB[:3, 3] = (lo + hi) / 2
        boxes.append((X_HB, np.maximum(hi - lo, c.voxel / 3)))
    return held, tuple(boxes)

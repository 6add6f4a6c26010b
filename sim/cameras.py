"""RGB-D cameras and the `Observation` type (the perceptual vocabulary of later packages).

Four cameras by default: ``front`` (across the table, facing the robot), ``left_shoulder`` and
``right_shoulder`` (behind the robot base, looking over the table) and ``wrist`` (on
``panda_hand``, looking along the fingers). Each gives colour (uint8 RGB), depth (float32 metres,
0 where nothing is within range) and an instance mask from the label image (int16: 0 background,
k > 0 the k-th name of `Observation.instances`: the scene's objects in scene order, then
"table", "robot" (arm and hand) and "particle"). Intrinsics K (3x3) and extrinsics X_WC (4x4
world-from-camera; camera frame +z forward, +x right, +y down) are recorded per image.

Rendering uses Drake's VTK engine (EGL, headless, no display needed) with added lights.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from pydrake.geometry import (
    ClippingRange,
    ColorRenderCamera,
    DepthRange,
    DepthRenderCamera,
    LightParameter,
    MakeRenderEngineVtk,
    RenderCameraCore,
    RenderEngineVtkParams,
    SceneGraph,
)
from pydrake.common.eigen_geometry import AngleAxis
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import Context, DiagramBuilder
from pydrake.systems.sensors import CameraInfo, RgbdSensor

RENDERER = "vtk"


@dataclass(frozen=True)
class CameraSpec:
    """A camera at `eye` looking at `target`, both in the frame of `parent` ("world" or a body
    name such as "panda_hand"); `up` is the direction that appears upwards in the image."""

    name: str
    eye: tuple[float, float, float]
    target: tuple[float, float, float]
    parent: str = "world"
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)
    fov_y: float = np.deg2rad(55.0)

    def X_PC(self) -> RigidTransform:
        return look_at(self.eye, self.target, self.up)

    def jittered(self, angle: float, rng: np.random.Generator) -> "CameraSpec":
        """The same camera turned about its eye by `angle` radians in a random direction (the
        viewing axis tilts by exactly `angle`): an evaluation split of unseen viewpoints."""
        eye, target = np.asarray(self.eye, float), np.asarray(self.target, float)
        d = target - eye
        axis = np.cross(d, rng.normal(size=3))
        axis /= np.linalg.norm(axis)
        R = RotationMatrix(AngleAxis(angle, axis)).matrix()
        return replace(self, target=tuple(float(v) for v in eye + R @ d))


DEFAULT_CAMERAS = (
    CameraSpec("front", (1.30, 0.0, 0.60), (0.50, 0.0, 0.02), fov_y=np.deg2rad(50.0)),
    CameraSpec("left_shoulder", (0.0, 0.75, 0.70), (0.55, 0.0, 0.0)),
    CameraSpec("right_shoulder", (0.0, -0.75, 0.70), (0.55, 0.0, 0.0)),
    CameraSpec("wrist", (0.07, 0.0, 0.02), (0.0, 0.0, 0.20), parent="panda_hand", up=(1.0, 0.0, 0.0),
               fov_y=np.deg2rad(75.0)),
)


@dataclass(frozen=True)
class CameraConfig:
    width: int = 128
    height: int = 128
    cameras: tuple[CameraSpec, ...] = DEFAULT_CAMERAS
    near: float = 0.01
    far: float = 4.0
    depth_range: tuple[float, float] = (0.02, 3.5)
    background: tuple[float, float, float] = (0.80, 0.86, 0.92)

    def __post_init__(self):
        if self.width < 8 or self.height < 8:
            raise ValueError(f"cameras: resolution must be at least 8x8, got {self.width}x{self.height}")
        names = [c.name for c in self.cameras]
        if len(set(names)) != len(names):
            raise ValueError(f"cameras: duplicate camera names in {names}")


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> RigidTransform:
    """Pose of a camera (z forward, y down) at `eye` looking at `target`."""
    eye, target, up = (np.asarray(v, float) for v in (eye, target, up))
    z = target - eye
    z /= np.linalg.norm(z)
    y = -up + np.dot(up, z) * z
    if np.linalg.norm(y) < 1e-6:
        raise ValueError("look_at: `up` is parallel to the viewing direction")
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    return RigidTransform(RotationMatrix(np.column_stack([x, y, z])), eye)


def make_renderer_params(background=(0.80, 0.86, 0.92)) -> RenderEngineVtkParams:
    """VTK params with a key, fill and head light (the default headlight leaves the table dark)."""
    params = RenderEngineVtkParams()
    params.default_clear_color = list(background)
    params.lights = [
        LightParameter(type="directional", frame="world", direction=[0.3, 0.2, -1.0], intensity=0.8),
        LightParameter(type="directional", frame="world", direction=[-0.6, -0.5, -0.6], intensity=0.35),
        LightParameter(type="directional", frame="camera", direction=[0.0, 0.0, 1.0], intensity=0.35),
    ]
    return params


def add_renderer(scene_graph: SceneGraph, background=(0.80, 0.86, 0.92)) -> None:
    if not scene_graph.HasRenderer(RENDERER):
        scene_graph.AddRenderer(RENDERER, MakeRenderEngineVtk(make_renderer_params(background)))


def intrinsics(width: int, height: int, fov_y: float) -> np.ndarray:
    info = CameraInfo(width=width, height=height, fov_y=fov_y)
    return info.intrinsic_matrix()


def render_cameras(width: int, height: int, fov_y: float, near: float, far: float,
                   depth_range: tuple[float, float]) -> tuple[ColorRenderCamera, DepthRenderCamera]:
    core = RenderCameraCore(RENDERER, CameraInfo(width=width, height=height, fov_y=fov_y),
                            ClippingRange(near, far), RigidTransform())
    return ColorRenderCamera(core, False), DepthRenderCamera(core, DepthRange(*depth_range))


def scene_points(rgb: np.ndarray, depth: np.ndarray, K: np.ndarray, X_WC: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World points (P, 3) float32 and their colours (P, 3) uint8 of every pixel with depth, over the
    cameras: rgb (C, H, W, 3) uint8, depth (C, H, W) metres (0: no return), K (C, 3, 3), X_WC (C, 4, 4)."""
    points, colours = [], []
    for c in range(len(rgb)):
        d = np.asarray(depth[c], np.float32)
        v, u = np.nonzero(d > 0)
        z = d[v, u]
        k = np.asarray(K[c], np.float32)
        xyz = np.stack([(u.astype(np.float32) + 0.5 - k[0, 2]) * z / k[0, 0],
                        (v.astype(np.float32) + 0.5 - k[1, 2]) * z / k[1, 1], z])
        X = np.asarray(X_WC[c], np.float32)
        points.append((X[:3, :3] @ xyz + X[:3, 3:4]).T)
        colours.append(np.asarray(rgb[c], np.uint8)[v, u])
    if not points:
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8)
    return np.concatenate(points), np.concatenate(colours)


@dataclass(frozen=True)
class CameraImage:
    """One camera's images at one instant."""

    name: str
    rgb: np.ndarray        # (H, W, 3) uint8
    depth: np.ndarray      # (H, W) float32 metres; 0 = no return within range
    mask: np.ndarray | None   # (H, W) int16 instance ids (0 = background / unnamed); None from a sealed world
    K: np.ndarray          # (3, 3) intrinsics
    X_WC: np.ndarray       # (4, 4) world-from-camera


@dataclass(frozen=True)
class Observation:
    """What a policy or grounding model may see at one instant (no privileged state)."""

    cameras: dict[str, CameraImage]
    instances: tuple[str, ...]   # mask value k > 0 is instances[k - 1]
    q: np.ndarray                # (7,) arm joint angles, rad
    dq: np.ndarray               # (7,) arm joint velocities, rad/s
    gripper: float               # finger opening, m (0 closed, 0.08 open)
    ee_pose: np.ndarray          # (4, 4) world-from-grasp-frame (between the fingertips)
    time: float

    def mask(self, camera: str, name: str) -> np.ndarray:
        """Boolean mask of instance `name` in `camera`'s image (truth: a sealed world gives none)."""
        if self.cameras[camera].mask is None:
            from sim.world import TruthSealed
            raise TruthSealed(f"mask({camera!r}, {name!r}): instance masks are truth; a sealed world's "
                              "observation carries none")
        try:
            k = self.instances.index(name) + 1
        except ValueError:
            raise KeyError(f"no instance {name!r}; instances: {self.instances}") from None
        return self.cameras[camera].mask == k


@dataclass
class CameraRig:
    """The RgbdSensor systems of a diagram, and how to read them."""

    config: CameraConfig
    sensors: dict[str, RgbdSensor] = field(default_factory=dict)
    K: dict[str, np.ndarray] = field(default_factory=dict)
    X_PC: dict[str, RigidTransform] = field(default_factory=dict)
    parents: dict[str, object] = field(default_factory=dict)  # camera -> plant Frame
    label_to_instance: np.ndarray | None = None

    @classmethod
    def add_to(cls, builder: DiagramBuilder, plant: MultibodyPlant, scene_graph: SceneGraph,
               config: CameraConfig) -> "CameraRig":
        add_renderer(scene_graph, config.background)
        rig = cls(config)
        for spec in config.cameras:
            color, depth = render_cameras(config.width, config.height, spec.fov_y, config.near, config.far,
                                          config.depth_range)
            if spec.parent == "world":
                frame = plant.world_frame()
                parent_id = scene_graph.world_frame_id()
            else:
                body = plant.GetBodyByName(spec.parent)
                frame = body.body_frame()
                parent_id = plant.GetBodyFrameIdOrThrow(body.index())
            sensor = builder.AddSystem(RgbdSensor(parent_id, spec.X_PC(), color, depth))
            sensor.set_name(f"camera_{spec.name}")
            builder.Connect(scene_graph.get_query_output_port(), sensor.query_object_input_port())
            rig.sensors[spec.name] = sensor
            rig.K[spec.name] = intrinsics(config.width, config.height, spec.fov_y)
            rig.X_PC[spec.name] = spec.X_PC()
            rig.parents[spec.name] = frame
        return rig

    def set_labels(self, n_instances: int) -> None:
        """Label k in 1..n_instances is instance k; every other label (reserved ones too) is 0."""
        lut = np.zeros(1 << 15, dtype=np.int16)
        lut[1:n_instances + 1] = np.arange(1, n_instances + 1, dtype=np.int16)
        self.label_to_instance = lut

    def render(self, root: Context, plant: MultibodyPlant, masks: bool = True) -> dict[str, CameraImage]:
        """Every camera's images; `masks=False` renders no label images (each mask None): a third of the
        renders that a sealed world, whose masks nobody may read, would throw away."""
        plant_ctx = plant.GetMyContextFromRoot(root)
        out = {}
        for name, sensor in self.sensors.items():
            ctx = sensor.GetMyContextFromRoot(root)
            rgba = sensor.color_image_output_port().Eval(ctx).data
            depth = np.array(sensor.depth_image_32F_output_port().Eval(ctx).data[:, :, 0], dtype=np.float32)
            depth[~np.isfinite(depth)] = 0.0
            mask = None
            if masks:
                label = sensor.label_image_output_port().Eval(ctx).data[:, :, 0]
                mask = self.label_to_instance[np.asarray(label, dtype=np.int64) & 0x7FFF]
            X_WP = self.parents[name].CalcPoseInWorld(plant_ctx)
            out[name] = CameraImage(name, np.array(rgba[:, :, :3]), depth, mask, self.K[name],
                                    (X_WP @ self.X_PC[name]).GetAsMatrix4())
        return out

"""Visual references (canonical views): each object alone, as SORNet and the thesis name objects.

`canonical_views(scene, size, seed)` renders every object of a scene by itself in a random
orientation (any yaw, tilted up to 40 degrees) (drawn from `seed` and the object's index), crops the image square around the
object's label mask with a small margin and resizes it to `size` x `size`. `object_masks(obs)`
gives each object's boolean mask in each camera view of an `Observation`.
"""
from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from PIL import Image
from pydrake.geometry import RenderLabel
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.systems.framework import DiagramBuilder

from sim import objects as lib
from sim.cameras import Observation, add_renderer, look_at, render_cameras
from sim.scene import SceneSpec

BACKGROUND = (0.5, 0.5, 0.5)
_SPACING = 3.0  # metres between objects in the studio: nothing else is in view


class CanonicalViews(Mapping):
    """name -> (size, size, 3) uint8 image; `background` is the (3,) uint8 backdrop colour."""

    def __init__(self, images: dict[str, np.ndarray], background: np.ndarray):
        self._images = images
        self.background = background

    def __getitem__(self, name: str) -> np.ndarray:
        return self._images[name]

    def __iter__(self):
        return iter(self._images)

    def __len__(self) -> int:
        return len(self._images)

    def stacked(self, names) -> np.ndarray:
        """(N, size, size, 3) in the order of `names`."""
        return np.stack([self._images[n] for n in names])


def random_rotation(rng: np.random.Generator, max_tilt: float = np.deg2rad(40.0)) -> RotationMatrix:
    """A random yaw (uniform) and a tilt of up to `max_tilt` about a random horizontal axis: every
    orientation an object shows on a table, without edge-on views of flat objects."""
    from pydrake.common.eigen_geometry import AngleAxis

    heading = rng.uniform(-np.pi, np.pi)
    tilt_axis = np.array([np.cos(heading), np.sin(heading), 0.0])
    tilt = RotationMatrix(AngleAxis(rng.uniform(0.0, max_tilt), tilt_axis))
    return tilt @ RotationMatrix.MakeZRotation(rng.uniform(-np.pi, np.pi))


def canonical_views(scene: SceneSpec, size: int = 32, seed: int = 0, render_size: int = 128,
                    margin: float = 0.08) -> CanonicalViews:
    """Render each object of `scene` alone; see the module docstring."""
    if size < 4 or render_size < size:
        raise ValueError(f"canonical_views: need 4 <= size <= render_size, got {size}, {render_size}")
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
    add_renderer(scene_graph, BACKGROUND)
    centres, radii = [], []
    for i, spec in enumerate(scene.objects):
        model = spec.model()
        rng = np.random.default_rng([seed, i])
        corners = model.link_corners()[model.links[0].name]
        lo, hi = corners.min(axis=0), corners.max(axis=0)
        centre = np.array([i * _SPACING, 0.0, 0.0])
        X_WB = RigidTransform(random_rotation(rng), centre) @ RigidTransform(-(lo + hi) / 2)
        added = lib.add_object(plant, spec.name, model, kind=spec.kind, color=spec.rgba, X_WB=X_WB, welded=True,
                               label=RenderLabel(i + 1), contact=lib.ContactParams(), hydroelastic=False)
        if added.joint is not None and spec.joint is not None:
            added.joint.set_default_positions([model.articulation.denormalise(spec.joint)])
        all_pts = np.concatenate(list(model.link_corners().values()))
        centres.append(centre)
        radii.append(float(np.max(np.linalg.norm(all_pts - (lo + hi) / 2, axis=1))))
    plant.Finalize()
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    query = scene_graph.get_query_output_port().Eval(scene_graph.GetMyContextFromRoot(context))
    fov = np.deg2rad(40.0)
    color_cam, _ = render_cameras(render_size, render_size, fov, 0.01, 10.0, (0.02, 9.0))
    images = {}
    for i, spec in enumerate(scene.objects):
        distance = 1.15 * radii[i] / np.sin(fov / 2)
        eye = centres[i] + distance * np.array([-0.6, -0.35, 0.72]) / np.linalg.norm([-0.6, -0.35, 0.72])
        X_WC = look_at(eye, centres[i])
        rgb = np.array(query.RenderColorImage(color_cam, scene_graph.world_frame_id(), X_WC).data[:, :, :3])
        label = np.array(query.RenderLabelImage(color_cam, scene_graph.world_frame_id(), X_WC).data[:, :, 0])
        images[spec.name] = _crop(rgb, label == i + 1, size, margin)
    return CanonicalViews(images, np.round(np.array(BACKGROUND) * 255).astype(np.uint8))


def _crop(rgb: np.ndarray, mask: np.ndarray, size: int, margin: float) -> np.ndarray:
    """Square crop around `mask` (plus `margin` of its extent), resized to size x size."""
    rows, cols = np.nonzero(mask)
    if len(rows) == 0:
        raise RuntimeError("canonical view: the object is not in view")
    r0, r1, c0, c1 = rows.min(), rows.max() + 1, cols.min(), cols.max() + 1
    half = max(r1 - r0, c1 - c0) * (0.5 + margin)
    cr, cc = (r0 + r1) / 2, (c0 + c1) / 2
    box = (int(round(cc - half)), int(round(cr - half)), int(round(cc + half)), int(round(cr + half)))
    pad = max(0, -min(box), max(box[2], box[3]) - min(rgb.shape[:2]))
    img = Image.fromarray(np.pad(rgb, ((pad, pad), (pad, pad), (0, 0)), mode="edge"))
    box = tuple(v + pad for v in box)
    return np.asarray(img.crop(box).resize((size, size), Image.BILINEAR))


def object_masks(obs: Observation, names=None) -> dict[str, dict[str, np.ndarray]]:
    """name -> camera -> boolean mask of that object in that camera's image."""
    names = obs.instances if names is None else names
    return {n: {c: obs.mask(c, n) for c in obs.cameras} for n in names}

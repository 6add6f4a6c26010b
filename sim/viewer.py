"""Optional Meshcat viewing: watch a world in a browser and save self-contained HTML recordings.

Nothing here is needed for headless runs; a `World` only imports it when given a `meshcat`::

    meshcat = start_meshcat()                # prints the URL to open
    world = World(scene, meshcat=meshcat)
    start_recording(world)
    ... world.move_to(...) ...
    save_recording(world, "episode.html")    # plays back offline in any browser
"""
from __future__ import annotations

from pathlib import Path

from pydrake.geometry import Meshcat, MeshcatParams, MeshcatVisualizer, MeshcatVisualizerParams, Role

from common.files import atomic_write_text


def start_meshcat(port: int | None = None, host: str = "localhost") -> Meshcat:
    """A Meshcat server on localhost (a free port from 7000 when `port` is None)."""
    meshcat = Meshcat(MeshcatParams(host=host, port=port))
    print(f"Meshcat: open {meshcat.web_url()}", flush=True)
    return meshcat


_RECORDER: Meshcat | None = None


def recording_meshcat() -> Meshcat:
    """This process's one Meshcat for recordings, emptied (a server per recording would hold a port
    each until collected); nothing is printed, nobody is meant to open it."""
    global _RECORDER
    if _RECORDER is None:
        _RECORDER = Meshcat(MeshcatParams())
    _RECORDER.Delete()
    return _RECORDER


def add_visualizer(builder, scene_graph, meshcat: Meshcat, publish_period: float = 1 / 32) -> MeshcatVisualizer:
    """Illustration geometry of `scene_graph` into `meshcat` (used by `World(meshcat=...)`)."""
    params = MeshcatVisualizerParams(publish_period=publish_period, role=Role.kIllustration)
    return MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat, params)


def _visualizer(world) -> MeshcatVisualizer:
    vis = world.visualizer
    if vis is None:
        raise RuntimeError("this world has no viewer: build it with World(scene, meshcat=start_meshcat())")
    return vis


def start_recording(world) -> None:
    """Record every published frame from now on (frames are kept in memory)."""
    vis = _visualizer(world)
    vis.DeleteRecording()
    vis.StartRecording(set_transforms_while_recording=True)


def save_recording(world, path: str | Path) -> Path:
    """Stop recording, publish the animation and write Meshcat's static HTML to `path` (atomic)."""
    vis = _visualizer(world)
    vis.ForcedPublish(vis.GetMyContextFromRoot(world.context))
    vis.StopRecording()
    vis.PublishRecording()
    path = Path(path)
    atomic_write_text(path, world.meshcat.StaticHtml())
    return path



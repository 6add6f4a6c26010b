"""Build a scene (random from a seed, or a YAML/JSON file), render its cameras to PNGs.

    python -m sim.show --seed 3 --out out/show
    python -m sim.show --scene scene.yaml --out out/show --html out/show/scene.html --settle 1.0
"""
from __future__ import annotations

from common.cli import command_parser

from common.report import fail

import sys
from pathlib import Path

import numpy as np
from PIL import Image

from sim.scene import DEFAULT_KINDS, SceneError, SceneSpec, random_scene


def _save_png(path: Path, array: np.ndarray) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    Image.fromarray(array).save(tmp, format="PNG")
    tmp.replace(path)


def main(argv=None) -> int:
    p = command_parser(__doc__, prog="python -m sim.show")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--seed", type=int, default=0, help="random scene seed (default 0)")
    src.add_argument("--scene", type=Path, help="scene YAML/JSON file instead of a random scene")
    p.add_argument("--kinds", default=",".join(DEFAULT_KINDS),
                   help=f"comma-separated object kinds of the random scene (default {','.join(DEFAULT_KINDS)})")
    p.add_argument("--out", type=Path, required=True, help="output folder for PNGs and scene.yaml")
    p.add_argument("--size", type=int, default=128, help="camera resolution in pixels (default 128)")
    p.add_argument("--settle", type=float, default=0.5, help="seconds of physics before rendering (default 0.5)")
    p.add_argument("--references", action="store_true", help="also write each object's canonical view")
    p.add_argument("--html", type=Path, help="save a Meshcat HTML recording of the settling to this file")
    args = p.parse_args(argv)

    from sim.cameras import CameraConfig
    from sim.world import World, WorldConfig

    try:
        scene = SceneSpec.load(args.scene) if args.scene else random_scene(args.seed, args.kinds.split(","))
    except (SceneError, OSError, ValueError) as err:
        return fail(err)
    if args.size < 8:
        p.error("--size must be at least 8")
    args.out.mkdir(parents=True, exist_ok=True)
    meshcat = None
    if args.html:
        from sim.viewer import start_meshcat
        meshcat = start_meshcat()
    world = World(scene, WorldConfig(cameras=CameraConfig(width=args.size, height=args.size)), meshcat=meshcat)
    if meshcat is not None:
        from sim.viewer import save_recording, start_recording
        start_recording(world)
    world.step(args.settle)
    obs = world.observe()
    scene.save(args.out / "scene.yaml")
    for name, cam in obs.cameras.items():
        _save_png(args.out / f"{name}_rgb.png", cam.rgb)
        d = cam.depth
        scaled = np.clip(d / max(float(d.max()), 1e-6) * 255, 0, 255).astype(np.uint8)
        _save_png(args.out / f"{name}_depth.png", scaled)
        colours = (np.random.default_rng(0).integers(40, 255, (len(obs.instances) + 1, 3))).astype(np.uint8)
        colours[0] = 0
        _save_png(args.out / f"{name}_mask.png", colours[cam.mask])
    if args.references:
        from sim.references import canonical_views
        views = canonical_views(scene, size=64, seed=args.seed if args.scene is None else 0)
        for name in views:
            _save_png(args.out / f"ref_{name}.png", views[name])
    if args.html:
        save_recording(world, args.html)
        print(f"wrote {args.html}")
    print(f"wrote {len(obs.cameras) * 3} images of {len(scene.objects)} objects to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

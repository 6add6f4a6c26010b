"""Simulator throughput: full observation sets per second and physics real-time factor during grasps.

    python benchmarks/sim_throughput.py [--renders 60] [--trials 3] [--out docs/sim_benchmark.md]

Pinned to one CPU core. Observation set = 4 cameras x (RGB + depth + instance mask) at 128x128
with the Panda and five objects in view (physics advanced 10 ms between sets, untimed, so every set renders
anew). Real-time factor = simulated seconds / seconds of a scripted top-down pick-and-lift of a
block among five objects (approach, descend, close, lift, hold), with the grasp checked afterwards
(`snapshot().held`). Both wall-clock and process-CPU time are reported: on a shared machine the
CPU figure is what one dedicated core gives. Writes a Markdown table (atomically) and prints it.
"""
from __future__ import annotations

from common.cli import command_parser

from common.report import publish

import os
import platform
import sys
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from sim.kinematics import PandaKinematics, scripted_pick  # noqa: E402
from sim.scene import SceneSpec, random_scene
from sim.world import PhysicsConfig, World, WorldConfig  # noqa: E402

FIVE = ("block", "block", "block", "cup", "bowl")


def five_object_scene(seed: int, particles: int = 0) -> SceneSpec:
    return random_scene(seed, FIVE, particles=(particles, particles))


def bench_render(n: int) -> dict:
    world = World(five_object_scene(0))
    world.step(0.2)
    world.observe()  # warm-up (first frame compiles shaders)
    wall = cpu = 0.0
    for _ in range(n):
        world.step(0.01)  # a new state, so that the set renders anew (not timed)
        w0, c0 = time.perf_counter(), time.process_time()
        obs = world.observe()
        wall += time.perf_counter() - w0
        cpu += time.process_time() - c0
    visible = [sum(obs.mask(c, o).sum() > 0 for c in obs.cameras) for o in world.scene.names]
    return {"sets_per_s_wall": n / wall, "sets_per_s_cpu": n / cpu, "ms_per_set": 1e3 * wall / n,
            "min_cameras_seeing_each_object": int(min(visible))}


def bench_grasp(physics: PhysicsConfig, trials: int, particles: int) -> dict:
    sim_t = wall = cpu = 0.0
    held = 0
    kin = None
    for seed in range(trials):
        scene = five_object_scene(100 + seed, particles)
        world = World(scene, WorldConfig(physics=physics, cameras=None))
        kin = kin or PandaKinematics(world.urdf)
        target = min((o for o in scene.objects if o.kind == "block"), key=lambda o: np.hypot(o.pose.x, o.pose.y))
        t0, w0, c0 = world.time, time.perf_counter(), time.process_time()
        ok = scripted_pick(world, target.name, lift=0.15, kin=kin)
        world.step(1.0)
        sim_t += world.time - t0
        wall += time.perf_counter() - w0
        cpu += time.process_time() - c0
        snap = world.snapshot()
        held += int(ok and target.name in snap.held and snap.objects[target.name].position[2] > 0.14)
    return {"rtf_wall": sim_t / wall, "rtf_cpu": sim_t / cpu, "held": held, "trials": trials}


def main(argv=None) -> int:
    p = command_parser(__doc__)
    p.add_argument("--renders", type=int, default=60, help="observation sets to time (default 60)")
    p.add_argument("--trials", type=int, default=3, help="pick-and-lift trials per physics setting (default 3)")
    p.add_argument("--out", type=Path, default=Path(__file__).resolve().parents[1] / "docs" / "sim_benchmark.md")
    p.add_argument("--quick", action="store_true", help="only the default physics setting")
    args = p.parse_args(argv)
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    os.environ.setdefault("LP_NUM_THREADS", "1")  # Mesa software rasteriser: one thread

    default = PhysicsConfig()
    ms = f"{default.time_step * 1e3:g} ms"
    settings = [(f"default: hydroelastic + fallback, SAP, {ms}", default, 0),
                (f"default ({ms}), cup with 6 particles", default, 6)]
    if not args.quick:
        settings += [("hydroelastic + fallback, SAP, 5 ms", replace(default, time_step=0.005), 0),
                     (f"point contact, SAP, {ms}", replace(default, contact_model="point"), 0)]
    render = bench_render(args.renders)
    rows = [(name, bench_grasp(cfg, args.trials, particles)) for name, cfg, particles in settings]

    lines = [
        "# Simulator throughput",
        "",
        f"`python benchmarks/sim_throughput.py` on {platform.node() or 'this machine'} "
        f"({os.cpu_count()} logical CPUs, pinned to one core; load average at start "
        f"{os.getloadavg()[0]:.1f}). Wall-clock figures suffer from other processes on a shared "
        "machine; CPU-time figures are what one dedicated core gives.",
        "",
        "## Observation sets (4 cameras x RGB + depth + instance mask, 128x128, Panda + 5 objects)",
        "",
        "| sets/s (wall) | sets/s (CPU) | ms per set (wall) | target |",
        "| --- | --- | --- | --- |",
        f"| {render['sets_per_s_wall']:.1f} | {render['sets_per_s_cpu']:.1f} | {render['ms_per_set']:.1f} | >= 25 |",
        "",
        f"Every object was seen by at least {render['min_cameras_seeing_each_object']} of the 4 cameras.",
        "",
        "## Physics during a grasp (arm + 5 objects: 3 blocks, a cup, a bowl; pick-and-lift, hold 1 s)",
        "",
        "| contact model / time step | real-time factor (wall) | real-time factor (CPU) | grasps held | target |",
        "| --- | --- | --- | --- | --- |",
    ]
    for name, r in rows:
        lines.append(f"| {name} | {r['rtf_wall']:.2f} | {r['rtf_cpu']:.2f} | {r['held']}/{r['trials']} | RTF >= 3, holds |")
    lines += [
        "",
        "Why the default: point contact is fastest and holds grasps, but a box resting on the table",
        "drifts (9 mm in 2 s: one contact point per box pair); hydroelastic keeps resting and stacked",
        "blocks still (tests/sim/test_physics.py). With 10 ms steps the hydroelastic modulus is 3e5 Pa:",
        "at 1e6 Pa a light broom became unstable above 7 ms. Cups have a 12 mm bottom so that falling",
        "particles do not tunnel through it.",
    ]
    text = "\n".join(lines) + "\n"
    return publish(text, args.out)


if __name__ == "__main__":
    sys.exit(main())

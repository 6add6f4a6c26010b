"""Expert success rate per task in physics, and dataset generation throughput.

    python benchmarks/expert_success.py [--tasks a,b] [--seeds 50] [--throughput N] [--out docs/expert_benchmark.md]

Success: one attempt per seed (no retries), seeds 1000..1000+N-1, the planner's plan from the
grounded initial state executed by the expert without cameras; success = the task's goal holds in
the physics world's symbolic state. Failures are listed by cause. Throughput (`--throughput N`):
`sim.generate` with the default configuration (4 cameras, 128 px) writing N training episodes of
each task with 2 workers into a temporary directory: demonstrations per minute, observations per
second, megabytes per episode.
"""
from __future__ import annotations

from common.cli import command_parser

import os
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

DEFAULT_TASKS = ("stack_blocks", "pick_and_lift", "slide_block_to_target", "turn_tap", "sweep_to_dustpan",
                 "meat_off_grill", "stack_wine", "push_buttons", "close_jar", "pour_from_cup_to_cup", "open_drawer")


def success_rate(task_name: str, seeds: list[int]) -> tuple[int, Counter, float]:
    from sim.expert import Expert
    from sim.motion import MotionFailure
    from sim.tasks import TaskError, get_task, plan_for
    from sim.world import World, WorldConfig

    task = get_task(task_name)
    ok, causes = 0, Counter()
    t0 = time.perf_counter()
    for seed in seeds:
        try:
            scene = task.scene(seed)
            world = World(scene, WorldConfig(cameras=None))
            world.step(0.3)
            plan = plan_for(task, scene, world.snapshot())
            Expert(world, seed=seed).execute(plan)
            if task.success(world):
                ok += 1
            else:
                causes["success_false"] += 1
        except MotionFailure as err:
            causes[err.cause] += 1
        except TaskError:
            causes["no_plan"] += 1
        except Exception as err:  # counted, reported
            causes[f"error:{type(err).__name__}"] += 1
    return ok, causes, time.perf_counter() - t0


def main() -> int:
    ap = command_parser(__doc__)
    ap.add_argument("--tasks", default=",".join(DEFAULT_TASKS))
    ap.add_argument("--seeds", type=int, default=50)
    ap.add_argument("--throughput", type=int, default=0, help="episodes per task for the throughput run (0: skip)")
    ap.add_argument("--out", default="docs/expert_benchmark.md")
    args = ap.parse_args()
    tasks = args.tasks.split(",")
    seeds = list(range(1000, 1000 + args.seeds))
    lines = ["# Expert success and generation throughput", "",
             f"`python benchmarks/expert_success.py --tasks {args.tasks} --seeds {args.seeds}"
             f"{f' --throughput {args.throughput}' if args.throughput else ''}` on {os.cpu_count()} CPUs "
             f"(shared machine). One attempt per seed, no retries.", "",
             "| task | success | rate | failures by cause | wall s per episode |", "|---|---|---|---|---|"]
    for t in tasks if seeds else ():   # --seeds 0: throughput only
        ok, causes, wall = success_rate(t, seeds)
        row = f"| {t} | {ok}/{len(seeds)} | {ok / len(seeds):.0%} | {', '.join(f'{k} {v}' for k, v in causes.items()) or '-'} | {wall / len(seeds):.1f} |"
        print(row, flush=True)
        lines.append(row)
    if args.throughput:
        from sim.dataset import episode_files
        from sim.generate import generate

        with tempfile.TemporaryDirectory() as d:
            t0 = time.perf_counter()
            counts = generate(d, tasks, args.throughput, workers=2, progress=False)
            wall = time.perf_counter() - t0
            files = episode_files(d)
            steps = sum(c["steps"] for per in counts.values() if isinstance(per, dict) for c in per.values())
            mb = sum(f.stat().st_size for f in files) / 1e6
        lines += ["", "## Generation throughput (default config: 4 cameras x 128 px, 2 workers)", "",
                  "| episodes saved | observations | wall s | demos/min | observations/s | MB/episode |",
                  "|---|---|---|---|---|---|",
                  f"| {len(files)} | {steps} | {wall:.0f} | {len(files) / wall * 60:.1f} | {steps / wall:.1f} | "
                  f"{mb / max(1, len(files)):.2f} |"]
        print("\n".join(lines[-4:]))
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    from common.files import atomic_write_text
    atomic_write_text(Path(args.out), "\n".join(lines) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

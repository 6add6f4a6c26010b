"""Where a demonstration's time goes: one process, one core, every task's episodes timed by phase.

    python benchmarks/generation_profile.py [--episodes 1] [--label NAME] [--out docs/generation_profile.md]

Each episode is `sim.generate`'s (the same seed, attempts and file), made in this process pinned to
one core with one thread for torch, OpenMP and Mesa's rasteriser. Phases are timed in CPU seconds of
this process (what one dedicated core spends: other processes on a shared machine leave it alone),
and exclusive (a phase called inside another counts once, in the inner one):

- world building: `World.reset` (the plant, the scene's models, the cameras);
- physics: `World.step` (Drake's simulator, the joint command included);
- rendering: `CameraRig.render` (every camera's RGB, depth and labels through VTK);
- true state: `sim.predicates.truth_arrays` (each observation's atoms: the labels);
- motion planning: the expert's IK, collision checkers and paths (`MotionPlanner`);
- symbolic planning: `sim.tasks.plan_for`;
- references: `canonical_views`;
- writing: `write_episode` (HDF5, compressed);
- other: the rest of the episode's CPU time (the expert's own Python, observations' copies).

Each run is kept in OUT's JSON beside it under `--label` (a later run with another label is a
column beside it), and the Markdown table is rewritten from all of them.
"""
from __future__ import annotations

from common.cli import command_parser
from common.files import atomic_write_text
from common.report import publish

import functools
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

PHASES = ("world building", "physics", "rendering", "true state", "motion planning", "symbolic planning",
          "references", "writing", "other")


class PhaseClock:
    """Exclusive CPU time per phase: wrapped callables push their phase; time spent in a nested
    wrapped call is taken from the caller's phase and given to the callee's."""

    def __init__(self):
        self.seconds = {p: 0.0 for p in PHASES}
        self.stack: list[list] = []          # [phase, start, child seconds]

    def wrap(self, owner, name: str, phase: str) -> None:
        fn = getattr(owner, name)

        @functools.wraps(fn)
        def timed(*args, **kwargs):
            self.stack.append([phase, time.process_time(), 0.0])
            try:
                return fn(*args, **kwargs)
            finally:
                ph, t0, child = self.stack.pop()
                total = time.process_time() - t0
                self.seconds[ph] += total - child
                if self.stack:
                    self.stack[-1][2] += total
        setattr(owner, name, timed)


def instrument() -> PhaseClock:
    import sim.generate
    import sim.predicates
    import sim.references
    import sim.tasks
    from sim.cameras import CameraRig
    from sim.motion import MotionPlanner
    from sim.world import World
    clock = PhaseClock()
    clock.wrap(World, "reset", "world building")
    clock.wrap(World, "step", "physics")
    clock.wrap(CameraRig, "render", "rendering")
    clock.wrap(sim.predicates, "truth_arrays", "true state")
    for name in ("_checker", "solve_ik", "reachable", "plan_transit", "plan_linear"):
        clock.wrap(MotionPlanner, name, "motion planning")
    clock.wrap(sim.tasks, "plan_for", "symbolic planning")
    clock.wrap(sim.references, "canonical_views", "references")
    clock.wrap(sim.generate, "write_episode", "writing")
    return clock


def profile(episodes: int) -> dict:
    import numpy as np
    from sim.generate import GenerationConfig, Job, run_job
    from sim.tasks import task_names
    clock = instrument()
    config = GenerationConfig()
    rows, wall, cpu = [], 0.0, 0.0
    with tempfile.TemporaryDirectory() as tmp:
        for task in task_names():
            for i in range(episodes):
                before = dict(clock.seconds)
                t0, c0 = time.perf_counter(), time.process_time()
                entry = run_job(Job("train", task, i, 0, f"{tmp}/{task}_{i}.h5", config))
                seconds = time.process_time() - c0
                wall += time.perf_counter() - t0
                cpu += seconds
                phases = {p: clock.seconds[p] - before[p] for p in PHASES}
                phases["other"] = seconds - sum(phases.values())
                rows.append({"task": task, "index": i, "status": entry["status"], "attempts": 1 + len(entry["failures"]),
                             "steps": entry.get("steps", 0), "seconds": seconds, "phases": phases})
                print(f"{task} {i}: {entry['status']} {seconds:.1f} s", flush=True)
    ok = [r for r in rows if r["status"] == "ok"]
    total = {p: float(np.sum([r["phases"][p] for r in rows])) for p in PHASES}
    total["other"] = cpu - sum(v for k, v in total.items() if k != "other")
    return {"episodes": len(ok), "attempts": sum(r["attempts"] for r in rows), "cpu": cpu, "wall": wall,
            "per_episode": cpu / max(1, len(ok)), "phases": total, "rows": rows,
            "machine": f"{platform.node()} ({os.cpu_count()} CPUs), load {os.getloadavg()[0]:.1f} at start"}


def table(runs: dict) -> str:
    labels = list(runs)
    lines = ["# Where a demonstration's time goes", "",
             "`python benchmarks/generation_profile.py --label NAME`: the eleven tasks' first training episode "
             "each (`sim.generate`'s seeds, failed attempts included), one process pinned to one core, one thread. "
             "CPU seconds per saved episode, by phase (exclusive):", "",
             "| phase | " + " | ".join(labels) + " |", "|---|" + "---|" * len(labels)]
    for p in PHASES:
        cells = []
        for lab in labels:
            r = runs[lab]
            s = r["phases"][p] / max(1, r["episodes"])
            cells.append(f"{s:.2f} ({100 * r['phases'][p] / r['cpu']:.0f}%)")
        lines.append(f"| {p} | " + " | ".join(cells) + " |")
    lines.append("| **an episode** | " + " | ".join(f"**{runs[lab]['per_episode']:.2f}**" for lab in labels) + " |")
    lines.append("| wall s an episode (on a shared machine) | " + " | ".join(
        f"{runs[lab]['wall'] / max(1, runs[lab]['episodes']):.2f}" for lab in labels) + " |")
    lines.append("| episodes saved / attempts | " + " | ".join(f"{runs[lab]['episodes']} / {runs[lab]['attempts']}"
                                                          for lab in labels) + " |")
    lines += ["", "Machines: " + "; ".join(f"{lab}: {runs[lab]['machine']}" for lab in labels), ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = command_parser(__doc__)
    ap.add_argument("--episodes", type=int, default=1, help="episodes a task (default 1)")
    ap.add_argument("--label", default="now", help="the column this run fills (default 'now')")
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parents[1] / "docs" / "generation_profile.md")
    args = ap.parse_args(argv)
    if args.episodes < 1:
        ap.error("--episodes: at least 1")
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    for var in ("OMP_NUM_THREADS", "LP_NUM_THREADS"):
        os.environ[var] = "1"
    import torch
    torch.set_num_threads(1)
    store = args.out.with_suffix(".json")
    runs = json.loads(store.read_text()) if store.is_file() else {}
    runs[args.label] = profile(args.episodes)
    atomic_write_text(store, json.dumps(runs, indent=1))
    return publish(table(runs), args.out)


if __name__ == "__main__":
    sys.exit(main())

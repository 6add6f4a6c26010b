"""python -m integration.run_task: the main job.

Today it builds the chosen tabletop task's planning problem through the planner's Python API
(objects, true atoms, goal), plans it and prints each step. Later issues put observation
(learned grounding) in front and execution (learned skills in Drake) behind the same loop.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from planner import Atom, Literal, PDDLError, load_domain, make_problem, parse_problem, solve
from planner.api import ALIASES
from planner.pddl import DOMAINS_DIR

TASKS_DIR = Path(DOMAINS_DIR) / "tabletop"
DEFAULT_TASK = "stack_blocks"


def task_names() -> list[str]:
    return sorted(p.stem for p in TASKS_DIR.glob("*.pddl"))


def task_state(name: str) -> tuple[dict[str, str], list[Atom], list[Literal]]:
    """Objects, true atoms and goal of a tabletop task (from its reference problem)."""
    domain = load_domain("tabletop")
    problem = parse_problem(TASKS_DIR / f"{name}.pddl", domain)
    init = sorted(Atom(a[0], *a[1:]) for a in problem.init)
    return dict(problem.objects), init, list(problem.goal_literals())


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m integration.run_task",
                                 description="Ground, plan and (in later issues) act on a tabletop task.")
    ap.add_argument("--task", default=DEFAULT_TASK, choices=task_names(),
                    help=f"tabletop task (default {DEFAULT_TASK})")
    ap.add_argument("--alias", default="lama-first", choices=sorted(ALIASES),
                    help="planner configuration (default lama-first)")
    ap.add_argument("--time-limit", type=float, default=30.0, help="planning time limit in seconds")
    args = ap.parse_args(argv)

    domain = load_domain("tabletop")
    objects, init, goal = task_state(args.task)
    print(f"task: {args.task}")
    print(f"objects: {', '.join(f'{o} - {t}' for o, t in objects.items())}")
    print(f"state: {len(init)} true atoms: {' '.join(map(str, init))}")
    print(f"goal: {' '.join(map(str, goal))}")
    t = time.perf_counter()
    try:
        problem = make_problem(domain, objects, init, goal, name=args.task)
    except PDDLError as e:
        print(f"failure: bad task state: {e}", file=sys.stderr)
        return 2
    result = solve(domain, problem, alias=args.alias, time_limit=args.time_limit)
    elapsed = time.perf_counter() - t
    if not result.solved:
        print(f"failure: no plan ({result.status.name.lower()}: {result.message})")
        return 1
    print(f"plan ({len(result.plan)} actions, {elapsed * 1000:.1f} ms, "
          f"{result.stats.expanded} states expanded):")
    for i, action in enumerate(result.plan, 1):
        print(f"  {i}. {action}")
    print("success: plan found (execution arrives with the policy issue)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""python -m planner DOMAIN PROBLEM: plan, print the plan in IPC format and search statistics."""
from __future__ import annotations

import argparse
import os
import sys
import time

from .api import ALIASES, SEARCHES, Status, resolve_config, solve
from .heuristics import HEURISTICS
from .pddl import PDDLError, parse_domain, parse_problem

EPILOG = """\
aliases:
""" + "\n".join(f"  {name:<12} {c.search} [{', '.join(c.heuristics)}]"
                + (" preferred" if c.preferred else "")
                + (f" (from {', '.join(c.preferred_from)})" if c.preferred and c.preferred_from else "")
                for name, c in ALIASES.items()) + """

heuristics: blind, goalcount, hmax, hadd, ff (preferred operators), lmcut (admissible),
  landmark (LAMA landmark count, preferred operators); lazy_greedy alternates over several
  (--heuristic ff,landmark).

exit codes: 0 solved, 11 unsolvable (proven), 12 search space exhausted (incomplete search),
  22 memory limit, 23 time limit, 31 bad input, 2 bad command line.
"""


def _write_atomic(path: str, text: str) -> None:
    import tempfile
    d = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(dir=d, prefix=".plan-")
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.replace(tmp, path)


def main(argv: list[str] | None = None) -> int:
    t_start = time.perf_counter()
    ap = argparse.ArgumentParser(
        prog="python -m planner", formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Plan for a PDDL domain and problem (STRIPS, typing, negative "
                    "preconditions, equality, constants, constant action costs).",
        epilog=EPILOG)
    ap.add_argument("domain", help="PDDL domain file")
    ap.add_argument("problem", help="PDDL problem file")
    ap.add_argument("--alias", choices=sorted(ALIASES),
                    help="a named configuration (default: lama-first unless --search/--heuristic)")
    ap.add_argument("--search", choices=SEARCHES,
                    help="search engine: lazy_greedy (deferred evaluation), eager_greedy, astar, "
                         "wastar (weight --weight)")
    ap.add_argument("--heuristic", metavar="H[,H]",
                    help=f"heuristic(s): {', '.join(HEURISTICS)}")
    ap.add_argument("--preferred", dest="preferred", action="store_true", default=None,
                    help="use preferred operators (lazy_greedy; default on there)")
    ap.add_argument("--no-preferred", dest="preferred", action="store_false",
                    help="do not use preferred operators")
    ap.add_argument("--boost", type=int, help="preferred-queue boost on progress (default 1000)")
    ap.add_argument("--weight", type=float, help="weight of h in wastar (default 5)")
    ap.add_argument("--time-limit", type=float, metavar="S", help="seconds for instantiation + search")
    ap.add_argument("--memory-limit", type=float, metavar="MB", help="peak resident memory in MB")
    ap.add_argument("--plan-file", metavar="F", help="also write the plan here (IPC format)")
    ap.add_argument("--strict", action="store_true",
                    help="also run pddlpy's full PDDL grammar over both files (about 0.1 s a file)")
    ap.add_argument("--json", action="store_true", help="print the result as one JSON object")
    ap.add_argument("-q", "--quiet", action="store_true", help="print only the plan")
    args = ap.parse_args(argv)
    try:
        config = resolve_config(args.alias, args.search, args.heuristic, args.preferred,
                                args.weight, args.boost)
    except ValueError as e:
        ap.error(str(e))
    try:
        t = time.perf_counter()
        domain = parse_domain(args.domain, strict=args.strict)
        problem = parse_problem(args.problem, domain, strict=args.strict)
        parse_time = time.perf_counter() - t
    except PDDLError as e:
        print(f"error: {e}", file=sys.stderr)
        if args.json:
            import json
            print(json.dumps({"status": Status.BAD_INPUT.name.lower(),
                              "exit_code": Status.BAD_INPUT.exit_code, "plan": [], "cost": None,
                              "times": {"total": time.perf_counter() - t_start},
                              "message": str(e)}))
        return Status.BAD_INPUT.exit_code
    result = solve(domain, problem, config, time_limit=args.time_limit,
                   memory_limit_mb=args.memory_limit)
    times = {"parse": parse_time, **result.times, "total": time.perf_counter() - t_start}
    if result.solved:
        text = result.plan_text()
        if args.plan_file:
            _write_atomic(args.plan_file, text)
    if args.json:
        import json
        print(json.dumps({
            "status": result.status.name.lower(), "exit_code": result.status.exit_code,
            "plan": [str(a) for a in result.plan], "cost": result.cost,
            "expanded": result.stats.expanded, "generated": result.stats.generated,
            "evaluated": result.stats.evaluated, "times": times, **result.task_size,
            "message": result.message}))
        return result.status.exit_code
    if result.solved:
        sys.stdout.write(text)
    if args.quiet:
        return result.status.exit_code
    s = result.stats
    print(f"Task: {result.task_size.get('atoms', 0)} atoms, {result.task_size.get('operators', 0)} operators")
    print(f"Search: {config.search} [{', '.join(config.heuristics)}]"
          + (" preferred" if config.preferred and config.search == "lazy_greedy" else ""))
    print(f"Expanded: {s.expanded}")
    print(f"Generated: {s.generated}")
    print(f"Evaluated: {s.evaluated}")
    print(f"Dead ends: {s.dead_ends}")
    print("Time: " + ", ".join(f"{k} {v:.3f}s" for k, v in times.items()))
    if result.solved:
        print(f"Plan length: {len(result.plan)} step(s).")
        print(f"Plan cost: {result.cost}")
        print("Solution found.")
    else:
        print(f"No solution: {result.status.name.lower().replace('_', ' ')} ({result.message})")
    return result.status.exit_code


if __name__ == "__main__":
    code = main()
    # skip the interpreter's teardown: freeing a large search's millions of objects one by one
    # takes seconds and changes nothing for a process that is about to end
    if sys.getprofile() is None and sys.gettrace() is None:   # (profilers report at exit)
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    sys.exit(code)

"""Our planner against pyperplan and Fast Downward on the same instances.

Every run is a separate process whose wall time is measured around the whole process (start-up,
parsing and translation included), one run at a time. Every plan is checked by the project's
validator (``planner.validate_files``) and, as a cross-check, by an independent pddlpy-based
simulation written here. Writes ``planner_benchmark.md`` (summary against the issue's targets
and the full table) and ``planner_benchmark.png`` (wall time against blocks) into ``--out``.

    .venv/bin/python benchmarks/planner_vs_peers.py --quick          # a few minutes
    .venv/bin/python benchmarks/planner_vs_peers.py                  # the full run (long)
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import re
import resource
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import pddlpy  # noqa: E402

from planner.ipc import fast_downward_script  # noqa: E402
from planner.ipc.generate import domain_path, generate, write_atomic  # noqa: E402

TABLETOP_DOMAIN = REPO / "planner" / "domains" / "tabletop.pddl"
TABLETOP_PROBLEMS = REPO / "planner" / "domains" / "tabletop"
#: Other IPC-style domains: (domain, sizes) solved with seed 1.
IPC_SIZES = {"gripper": (10, 30), "logistics": (6, 12), "miconic": (10, 30),
             "rovers-lite": (6, 14), "ferry": (8, 20)}
IPC_SIZES_QUICK = {"gripper": (8,), "logistics": (5,), "miconic": (8,), "rovers-lite": (6,),
                   "ferry": (6,)}
#: Exit codes shared by our planner and Fast Downward.
EXIT_STATUS = {0: "solved", 10: "unsolvable", 11: "unsolvable", 12: "incomplete",
               22: "memory limit", 23: "timeout", 31: "bad input"}


# ----------------------------------------------------------------------------------------------
# instances and tools


@dataclass(frozen=True)
class Instance:
    """One planning task: ``family`` groups instances of one domain, ``size`` orders them."""
    family: str
    name: str
    domain: Path
    problem: Path
    size: int


@dataclass(frozen=True)
class Tool:
    """A planner configuration: ``command(domain, problem, plan_file, workdir)`` gives argv."""
    name: str
    command: Callable[[Path, Path, Path, Path], list[str]]
    expanded_pattern: str
    strips_only: bool = False  # pyperplan: no negative preconditions, no equality
    optimal: bool = False  # A*: run on the smallest instance of each other IPC domain only


@dataclass
class Result:
    instance: Instance
    tool: str
    status: str  # solved, timeout, unsolvable, incomplete, memory limit, unsupported, error, ...
    wall_s: float
    cpu_s: Optional[float] = None  # user + system time of the process and the children it waited for
    expanded: Optional[int] = None
    plan_length: Optional[int] = None
    valid: Optional[bool] = None
    message: str = ""
    phases: dict = field(default_factory=dict)


def _ours(*options: str) -> Callable[[Path, Path, Path, Path], list[str]]:
    return lambda d, p, plan, work: [sys.executable, "-m", "planner", str(d), str(p),
                                     *options, "--plan-file", str(plan)]


def _fd(driver: tuple[str, ...], search: tuple[str, ...] = ()
        ) -> Callable[[Path, Path, Path, Path], list[str]]:
    """Driver options (``--alias``) go before the files, search options after them."""
    return lambda d, p, plan, work: [sys.executable, str(fast_downward_script()), "--plan-file",
                                     str(plan), "--sas-file", str(work / "output.sas"),
                                     *driver, str(d), str(p), *search]


def _pyperplan(d: Path, p: Path, plan: Path, work: Path) -> list[str]:
    return [str(Path(sys.executable).with_name("pyperplan")), "-s", "gbf", "-H", "hff", str(d),
            str(p)]


TOOLS = {t.name: t for t in [
    Tool("ours-lama", _ours("--alias", "lama-first"), r"Expanded:\s*(\d+)"),
    Tool("ours-lazy-ff", _ours("--search", "lazy_greedy", "--heuristic", "ff"),
         r"Expanded:\s*(\d+)"),
    Tool("ours-astar-lmcut", _ours("--search", "astar", "--heuristic", "lmcut"),
         r"Expanded:\s*(\d+)", optimal=True),
    Tool("pyperplan-gbf-hff", _pyperplan, r"(\d+) Nodes expanded", strips_only=True),
    Tool("fd-lama", _fd(("--alias", "lama-first")), r"Expanded (\d+) state"),
    Tool("fd-astar-lmcut", _fd((), ("--search", "astar(lmcut())")), r"Expanded (\d+) state",
         optimal=True),
]}


def make_instances(sizes: list[int], seeds: list[int], ipc_sizes: dict[str, tuple[int, ...]],
                   tabletop: bool, workdir: Path) -> list[Instance]:
    """Generate the IPC instances into ``workdir`` and list the tabletop problems."""
    out = []
    for size in sizes:
        for seed in seeds:
            out.append(_generated("blocksworld", size, seed, workdir))
    for name, name_sizes in ipc_sizes.items():
        for size in name_sizes:
            out.append(_generated(name, size, 1, workdir))
    if tabletop:
        for p in sorted(TABLETOP_PROBLEMS.glob("*.pddl")):
            out.append(Instance("tabletop", p.stem, TABLETOP_DOMAIN, p, 0))
    return out


def _generated(name: str, size: int, seed: int, workdir: Path) -> Instance:
    path = workdir / f"{name}-{size}-s{seed}.pddl"
    path.write_text(generate(name, size, seed))
    return Instance(name, path.stem, domain_path(name), path, size)


# ----------------------------------------------------------------------------------------------
# running one tool on one instance


def _limit_memory(mb: int) -> Callable[[], None]:
    def apply() -> None:
        resource.setrlimit(resource.RLIMIT_AS, (mb << 20, mb << 20))
    return apply


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def run_process(argv: list[str], cwd: Path, env: dict, limit_s: float,
                memory_mb: int) -> tuple[Optional[int], float, float, str]:
    """Run ``argv`` to completion or ``limit_s``: (exit code or None on timeout, wall seconds,
    CPU seconds, output). CPU time is less disturbed than wall time by other load."""
    cpu0 = _children_cpu()
    t0 = time.perf_counter()
    proc = subprocess.Popen(argv, cwd=cwd, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True,
                            preexec_fn=_limit_memory(memory_mb))
    try:
        out, _ = proc.communicate(timeout=limit_s)
        rc: Optional[int] = proc.returncode
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, _ = proc.communicate()
        rc = None
    wall = time.perf_counter() - t0
    return rc, wall, _children_cpu() - cpu0, out or ""


def plan_steps(path: Path) -> list[str]:
    """The actions of an IPC plan file, one ``(name arg ...)`` a line; comments skipped."""
    return [ln.strip().lower() for ln in path.read_text().splitlines()
            if ln.strip().startswith("(")]


def parse_phases(output: str) -> dict[str, float]:
    """Per-phase seconds from our planner's line ``Time: parse 0.086s, ground 0.006s, ...``."""
    lines = [ln for ln in output.splitlines() if ln.startswith("Time:")]
    if not lines:
        return {}
    return {k: float(v) for k, v in re.findall(r"([a-z_]+) (\d+(?:\.\d+)?)s", lines[-1])}


def run_tool(tool: Tool, inst: Instance, limit_s: float, memory_mb: int,
             validators: "Validators") -> Result:
    """Solve ``inst`` with ``tool`` in a fresh temporary directory and validate the plan."""
    with tempfile.TemporaryDirectory(prefix="bench-") as tmp:
        work = Path(tmp)
        problem = work / inst.problem.name  # pyperplan writes PROBLEM.soln next to the problem
        shutil.copyfile(inst.problem, problem)
        plan = work / "plan.txt"
        env = dict(os.environ, PYTHONHASHSEED="0",
                   PYTHONPATH=os.pathsep.join(filter(None, [str(REPO),
                                                            os.environ.get("PYTHONPATH")])))
        argv = tool.command(inst.domain, problem, plan, work)
        rc, wall, cpu, out = run_process(argv, work, env, limit_s, memory_mb)
        if tool.name.startswith("pyperplan"):
            plan = problem.with_name(problem.name + ".soln")
        m = re.findall(tool.expanded_pattern, out)
        res = Result(inst, tool.name, "", wall, cpu, expanded=int(m[-1]) if m else None,
                     phases=parse_phases(out) if tool.name.startswith("ours") else {})
        if rc is None:
            res.status, res.wall_s, res.cpu_s = "timeout", limit_s, None
        elif rc == 0 and plan.is_file():
            res.status = "solved"
        elif tool.strips_only and re.search(r"SemanticError|ParseError|not supported", out):
            res.status = "unsupported"
            res.message = _last_line(out, r"Error")
        elif tool.strips_only and "No solution could be found" in out:
            res.status = "unsolvable"
        elif rc in EXIT_STATUS and rc != 0:
            res.status = EXIT_STATUS[rc]
            if rc == 31:
                res.message = _last_line(out)
        else:
            res.status = "error"
            res.message = f"exit {rc}" + ("" if rc else " without a plan file") + ": " + \
                _last_line(out)
        if res.status == "solved":
            steps = plan_steps(plan)
            res.plan_length = len(steps)
            res.valid, res.message = validators.check(inst, plan, tool.name)
        return res


def _last_line(text: str, containing: str = "") -> str:
    lines = [ln.strip() for ln in text.splitlines() if ln.strip() and containing in ln]
    return lines[-1][:200] if lines else ""


# ----------------------------------------------------------------------------------------------
# validation: the project's validator and an independent pddlpy simulation as a cross-check


def _sexprs(text: str) -> list:
    """Parse PDDL text into nested lists of lower-case tokens."""
    tokens = re.findall(r"\(|\)|[^\s()]+", re.sub(r";[^\n]*", "", text).lower())
    stack: list[list] = [[]]
    for tok in tokens:
        if tok == "(":
            stack.append([])
        elif tok == ")":
            done = stack.pop()
            stack[-1].append(done)
        else:
            stack[-1].append(tok)
    return stack[0]


def _goal_of(problem_text: str) -> list:
    for item in _sexprs(problem_text)[0]:
        if isinstance(item, list) and item and item[0] == ":goal":
            return item[1]
    raise ValueError("problem has no :goal")


def _holds(formula: list, state: set) -> bool:
    """Evaluate a ground goal formula (and / or / not / = / atom) in ``state``."""
    head = formula[0] if formula else "and"
    if head == "and":
        return all(_holds(f, state) for f in formula[1:])
    if head == "or":
        return any(_holds(f, state) for f in formula[1:])
    if head == "not":
        return not _holds(formula[1], state)
    if head == "=":
        return formula[1] == formula[2]
    return tuple(formula) in state


class PddlpySimulation:
    """Apply a plan step by step with pddlpy's lifted operator trees (types, preconditions with
    negation and equality, add-after-delete effects) and check the goal, parsed here because
    pddlpy's ``goals()`` drops negations."""

    def __init__(self, domain: Path, problem: Path) -> None:
        self.dp = pddlpy.DomainProblem(str(domain), str(problem))
        self.ops = {name.lower(): op for name, op in self.dp.domain.operators.items()}
        self.objects = {o.lower(): (t.lower() if t else None)
                        for o, t in self.dp.worldobjects().items()}
        self.parents = {t.lower(): (s.lower() if s else None) for t, s in self.dp.types().items()}
        self.init = {tuple(x.lower() for x in a.predicate) for a in self.dp.initialstate()}
        self.goal = _goal_of(problem.read_text())

    def _is_a(self, obj_type: Optional[str], wanted: Optional[str]) -> bool:
        if wanted in (None, "object"):
            return True
        seen = set()
        while obj_type is not None and obj_type not in seen:
            if obj_type == wanted:
                return True
            seen.add(obj_type)
            obj_type = self.parents.get(obj_type)
        return False

    def check(self, steps: list[str]) -> tuple[bool, str]:
        state = set(self.init)
        for i, step in enumerate(steps, 1):
            name, *args = step.strip("()").split()
            op = self.ops.get(name)
            if op is None:
                return False, f"step {i} {step}: no action {name!r}"
            params = list(op.variable_list.items())
            if len(params) != len(args):
                return False, f"step {i} {step}: {name} takes {len(params)} arguments"
            for (var, vtype), arg in zip(params, args):
                if arg not in self.objects:
                    return False, f"step {i} {step}: unknown object {arg!r}"
                if not self._is_a(self.objects[arg], vtype and vtype.lower()):
                    return False, f"step {i} {step}: {arg} is not a {vtype}"
            binding = dict(zip([v for v, _ in params], args))
            if op.precondition_tree is not None:
                pre = op.precondition_tree.ground(binding, self.dp)
                if not pre.holds(state, {}):
                    return False, f"step {i} {step}: precondition {pre} does not hold"
            eff = pddlpy.pddl.GroundEffects()
            op.effect_tree.compile(binding, self.dp, eff, None)
            add, dele = set(eff.add), set(eff.dele)
            for ce in eff.cond:
                if ce.condition.holds(state, {}):
                    add |= ce.add
                    dele |= ce.dele
            state = (state - dele) | add
        if not _holds(self.goal, state):
            return False, "goal does not hold at the end of the plan"
        return True, ""


class Validators:
    """Both validators, with the parsed simulation cached per instance. A plan is valid when
    both accept it; where the project's validator cannot read the task, the simulation decides
    and the failure is noted once per instance."""

    def __init__(self) -> None:
        try:
            from planner import validate_files
            self.project: Optional[Callable] = validate_files
        except ImportError:
            self.project = None
        self._sims: dict[Path, PddlpySimulation] = {}
        self.notes: dict[str, str] = {}  # instance -> why planner.validate_files could not check it
        self.disagreements: list[str] = []

    def check(self, inst: Instance, plan: Path, tool: str) -> tuple[bool, str]:
        if inst.problem not in self._sims:
            self._sims[inst.problem] = PddlpySimulation(inst.domain, inst.problem)
        ok, msg = self._sims[inst.problem].check(plan_steps(plan))
        if self.project is None:
            return ok, msg
        try:
            res = self.project(str(inst.domain), str(inst.problem), str(plan))
        except Exception as e:  # noqa: BLE001 - a crash of the validator is a finding too
            self.notes.setdefault(inst.name, f"{type(e).__name__}: {e}")
            return ok, msg
        if bool(res.ok) != ok:
            note = (f"{tool} on {inst.name}: planner.validate_files says ok={bool(res.ok)} "
                    f"({res.message}), the pddlpy simulation says ok={ok} ({msg})")
            self.disagreements.append(note)
            return False, "validators disagree: " + note
        return ok, msg or ("" if res.ok else str(res.message))


# ----------------------------------------------------------------------------------------------
# in-process timing of the tabletop problems through the Python API

_API_TIMER = r"""
import json, sys, time
import planner
out = {}
for domain_file, problem_file in json.loads(sys.argv[1]):
    files, solves = [], []
    for _ in range(3):
        t0 = time.perf_counter()
        result = planner.solve_files(domain_file, problem_file, alias="lama-first")
        files.append(time.perf_counter() - t0)
    domain = planner.parse_domain(domain_file)
    problem = planner.parse_problem(problem_file, domain)
    for _ in range(3):
        t0 = time.perf_counter()
        planner.solve(domain, problem, alias="lama-first")
        solves.append(time.perf_counter() - t0)
    out[problem_file] = {"files_s": sorted(files)[1], "solve_s": sorted(solves)[1],
                         "status": str(result.status), "plan_length": len(result.plan)}
print("RESULT " + json.dumps(out))
"""


def time_api(instances: list[Instance], limit_s: float) -> tuple[dict, str]:
    """Per problem, the median of 3 in-process ``planner.solve_files`` calls (parse included)
    and of 3 ``planner.solve`` calls on the parsed task (grounding + search, as the integration
    layer calls it)."""
    pairs = [(str(i.domain), str(i.problem)) for i in instances]
    env = dict(os.environ, PYTHONHASHSEED="0", PYTHONPATH=str(REPO))
    try:
        proc = subprocess.run([sys.executable, "-c", _API_TIMER, json.dumps(pairs)], env=env,
                              capture_output=True, text=True, timeout=limit_s)
    except subprocess.TimeoutExpired:
        return {}, "timed out"
    for line in proc.stdout.splitlines():
        if line.startswith("RESULT "):
            return json.loads(line[7:]), ""
    return {}, _last_line(proc.stderr) or f"exit {proc.returncode}"


# ----------------------------------------------------------------------------------------------
# report


def _fmt_time(r: Result) -> str:
    if r.status == "solved":
        return f"{r.wall_s:.2f}"
    if r.status in ("timeout", "skipped"):
        return f"> {r.wall_s:.0f}"
    return "-"


def _median(xs: list[float]) -> float:
    return statistics.median(xs) if xs else float("nan")


def _capped(r: Optional[Result], limit: float) -> Optional[float]:
    """Wall time, with unsolved runs that hit a limit counted as the limit; None if not run."""
    if r is None or r.status in ("unsupported", "not run"):
        return None
    return r.wall_s if r.status == "solved" and r.valid else limit


def _cpu_ratio(pairs: list[tuple[Instance, Result, Result]]) -> str:
    """Median CPU-time ratio a/b over pairs where both solved validly (robust to other load)."""
    r = [a.cpu_s / b.cpu_s for _, a, b in pairs
         if a.valid and b.valid and a.cpu_s and b.cpu_s]
    return (f"; by CPU time faster on {sum(x < 1 for x in r)}/{len(r)}, ratio median "
            f"{_median(r):.2f}") if r else ""


def summarize(results: list[Result], limit: float, api_times: dict, api_note: str) -> list[str]:
    by = {(r.instance.name, r.tool): r for r in results}
    insts = {r.instance.name: r.instance for r in results}
    tools = {r.tool for r in results}
    lines = []

    def pairs(a: str, b: str, keep: Callable[[Instance], bool]):
        for name, inst in insts.items():
            if keep(inst) and (name, a) in by and (name, b) in by:
                yield inst, by[name, a], by[name, b]

    def bw(lo: int, hi: int) -> Callable[[Instance], bool]:
        return lambda i: i.family == "blocksworld" and lo <= i.size <= hi

    ours, pyp, fd = "ours-lazy-ff", "pyperplan-gbf-hff", "fd-lama"
    if {ours, pyp} <= tools:
        ps = list(pairs(ours, pyp, bw(10, 30)))
        speed = [_capped(q, limit) / _capped(o, limit) for _, o, q in ps]
        lower = any(q.status in ("timeout", "skipped") for _, _, q in ps)
        if speed:
            lines.append(f"- Median speedup of ours (lazy GBFS h^FF, preferred operators) over "
                         f"pyperplan GBFS h^FF on blocksworld 10-30 blocks: "
                         f"{'>= ' if lower else ''}{_median(speed):.1f}x over {len(speed)} "
                         f"instances (target >= 10x; pyperplan timeouts count as {limit:.0f} s)")
        both = [(o, q) for _, o, q in ps if o.plan_length is not None and q.plan_length is not None]
        if both:
            longer = [f"{o.instance.name} ({o.plan_length} vs {q.plan_length})"
                      for o, q in both if o.plan_length > q.plan_length]
            lines.append(f"- Plan length, ours vs pyperplan where both solved (10-30 blocks): "
                         f"{sum(o.plan_length for o, _ in both)} vs "
                         f"{sum(q.plan_length for _, q in both)} steps in total over "
                         f"{len(both)} instances; ours longer on "
                         f"{', '.join(longer) if longer else 'none'} (target: none)")
    for tool in ("ours-lazy-ff", "ours-lama"):
        fifty = [by[n, tool] for n, i in insts.items() if i.family == "blocksworld"
                 and i.size == 50 and (n, tool) in by]
        if fifty:
            solved = [r for r in fifty if r.status == "solved" and r.valid]
            worst = max((_capped(r, limit) for r in fifty), default=0.0)
            lines.append(f"- 50 blocks with {tool}: {len(solved)}/{len(fifty)} solved and valid, "
                         f"slowest {'>= ' if len(solved) < len(fifty) else ''}{worst:.2f} s "
                         f"(target: solved in under 10 s)")
    for tool in ("ours-lama", "ours-lazy-ff"):
        if {tool, fd} <= tools:
            ps = list(pairs(tool, fd, bw(0, 20)))
            ratio = [_capped(o, limit) / _capped(f, limit) for _, o, f in ps]
            if ratio:
                lines.append(f"- {tool} / FD lama-first wall time on blocksworld <= 20 blocks: "
                             f"median {_median(ratio):.2f}, worst {max(ratio):.2f} over "
                             f"{len(ratio)} instances{_cpu_ratio(ps)} (target <= 3)")
    for tool in ("ours-lama", "ours-lazy-ff"):
        if {tool, fd} <= tools:
            tt = list(pairs(tool, fd, lambda i: i.family == "tabletop"))
            ratio = [_capped(o, limit) / _capped(f, limit) for _, o, f in tt]
            if ratio:
                faster = sum(r < 1 for r in ratio)
                lines.append(f"- Tabletop, {tool} vs FD lama-first wall time: faster on "
                             f"{faster}/{len(ratio)} problems, median ratio {_median(ratio):.2f}"
                             f"{_cpu_ratio(tt)} (target: faster on every problem)")
    tab = [by[n, "ours-lama"] for n, i in insts.items() if i.family == "tabletop"
           and (n, "ours-lama") in by]
    if tab:
        inner = []
        for r in tab:
            g = sum(v for k, v in r.phases.items() if k in ("instantiate", "heuristic_setup", "search"))
            inner.append(g if r.phases else float("nan"))
        solved = sum(r.status == "solved" and bool(r.valid) for r in tab)
        if any(x == x for x in inner):
            lines.append(f"- Tabletop with ours-lama, grounding + heuristic set-up + search from "
                         f"the printed phase times: max {max(x for x in inner if x == x) * 1000:.1f} ms, median "
                         f"{_median([x for x in inner if x == x]) * 1000:.1f} ms; "
                         f"{solved}/{len(tab)} solved and valid (target: each under 100 ms)")
        else:
            lines.append(f"- Tabletop with ours-lama: {solved}/{len(tab)} solved and valid; "
                         f"no per-phase times found in its output")
    if api_times:
        files = [v["files_s"] for v in api_times.values()]
        solve = [v["solve_s"] for v in api_times.values()]
        lines.append(f"- Tabletop in-process through the Python API, median of 3 per problem over "
                     f"{len(solve)} problems: `planner.solve(domain, problem, alias='lama-first')`"
                     f" (grounding + search) max {max(solve) * 1000:.1f} ms, median "
                     f"{_median(solve) * 1000:.1f} ms; `planner.solve_files` (parse included) "
                     f"max {max(files) * 1000:.1f} ms, median {_median(files) * 1000:.1f} ms "
                     f"(target: under 100 ms including grounding)")
    elif api_note:
        lines.append(f"- Python API timing of the tabletop problems not available: {api_note}")
    invalid = [f"{r.tool} on {r.instance.name}: {r.message}" for r in results
               if r.status == "solved" and r.valid is False]
    lines.append(f"- Invalid plans: {len(invalid)}" + ("".join(f"\n  - {x}" for x in invalid)))
    errors = [f"{r.tool} on {r.instance.name}: {r.status} {r.message}".strip() for r in results
              if r.status in ("error", "bad input", "incomplete", "unsolvable")]
    lines.append(f"- Errors / wrong verdicts (every instance is solvable): {len(errors)}" +
                 "".join(f"\n  - {x}" for x in errors))
    return lines


def write_plot(results: list[Result], limit: float, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 5))
    for tool in TOOLS:
        rs = [r for r in results if r.tool == tool and r.instance.family == "blocksworld"]
        sizes = sorted({r.instance.size for r in rs})
        xs, ys, tx, ty = [], [], [], []
        for s in sizes:
            at = [r for r in rs if r.instance.size == s]
            xs.append(s)
            ys.append(_median([_capped(r, limit) for r in at]))
            if not all(r.status == "solved" and r.valid for r in at):
                tx.append(s)
                ty.append(ys[-1])
        if xs:
            line, = ax.plot(xs, ys, "o-", label=tool)
            ax.plot(tx, ty, "x", color=line.get_color(), markersize=11, markeredgewidth=2)
    ax.axhline(limit, color="grey", linestyle="--", linewidth=0.8)
    ax.text(ax.get_xlim()[0], limit * 1.08, f"time limit {limit:.0f} s (x: a seed not solved, "
            f"counted as the limit)", fontsize=8, color="grey")
    ax.set_yscale("log")
    ax.set_xlabel("blocks")
    ax.set_ylabel("wall time of the whole process [s] (median over seeds)")
    ax.set_title("Random blocksworld, one run at a time on a 2-core machine")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    tmp = path.with_name("." + path.name + ".tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    os.replace(tmp, path)


def write_markdown(results: list[Result], summary: list[str], args: argparse.Namespace,
                   env_line: str, env_loads: tuple, path: Path, plot_name: str, elapsed_s: float) -> None:
    lines = ["# Planner benchmark: ours vs pyperplan vs Fast Downward", "",
             f"Written by `{' '.join(['benchmarks/planner_vs_peers.py', *sys.argv[1:]])}`"
             f" on {datetime.date.today().isoformat()} ({elapsed_s / 60:.1f} min).",
             f"{env_line}; load average (1 min) {env_loads[0]:.2f} at the start, "
             f"{os.getloadavg()[0]:.2f} at the end (the machine is shared: compare the CPU "
             f"column where wall times look disturbed).", "",
             f"Each run is one process, run one at a time, time limit {args.time_limit:.0f} s, "
             f"memory limit {args.memory_limit} MiB; wall time is measured around the whole "
             "process (start-up, parsing, translation/grounding and search). Expanded states are "
             "each tool's own count. Valid: checked by the project's validator "
             "(`planner.validate_files`, when present) and an independent pddlpy simulation. "
             "pyperplan supports neither negative preconditions nor equality "
             "(tabletop, rovers-lite, ferry: unsupported). After a tool hits the limit on every "
             "seed of a size, larger sizes of that domain are skipped for it (`> limit`), "
             "except pyperplan and ours-lazy-ff on blocksworld 10-30 (the target range). "
             "The A* configurations run on the smallest instance of each other IPC domain only.",
             "",
             "## Against the targets", "", *summary, "",
             f"![wall time vs blocks]({plot_name})", "",
             "## Blocksworld, median wall time [s] over seeds", ""]
    tools = [t for t in TOOLS if any(r.tool == t for r in results)]
    bw = [r for r in results if r.instance.family == "blocksworld"]
    sizes = sorted({r.instance.size for r in bw})
    lines += ["| blocks | " + " | ".join(tools) + " |", "|---" * (len(tools) + 1) + "|"]
    for s in sizes:
        cells = []
        for t in tools:
            rs = [r for r in bw if r.tool == t and r.instance.size == s]
            ok = [r.wall_s for r in rs if r.status == "solved"]
            cells.append(f"{_median(ok):.2f} ({len(ok)}/{len(rs)})" if ok else
                         (f"> {args.time_limit:.0f}" if rs else "-"))
        lines.append(f"| {s} | " + " | ".join(cells) + " |")
    lines += ["", "(n/m: solved n of m seeds; the median is over the solved ones)", "",
              "## All runs", "",
              "| instance | tool | status | wall [s] | CPU [s] | expanded | plan length | valid |",
              "|---|---|---|---|---|---|---|---|"]
    for r in results:
        valid = {True: "yes", False: "**NO**", None: "-"}[r.valid]
        status = r.status + (f": {r.message}" if r.message and r.status != "solved" else "")
        if r.valid is False:
            valid += f" ({r.message})"
        lines.append(f"| {r.instance.name} | {r.tool} | {status.replace('|', '/')} | "
                     f"{_fmt_time(r)} | {'' if r.cpu_s is None else f'{r.cpu_s:.2f}'} | "
                     f"{'' if r.expanded is None else r.expanded} | "
                     f"{'' if r.plan_length is None else r.plan_length} | "
                     f"{valid.replace('|', '/')} |")
    write_atomic(path, "\n".join(lines) + "\n")


def _environment() -> str:
    cpu = "unknown CPU"
    try:
        for ln in Path("/proc/cpuinfo").read_text().splitlines():
            if ln.startswith("model name"):
                cpu = ln.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"Machine: {cpu}, {os.cpu_count()} cores; Python {platform.python_version()}"


# ----------------------------------------------------------------------------------------------


def main(argv: Optional[list[str]] = None) -> int:
    parser = argparse.ArgumentParser(
        description="Solve the same instances with our planner (lama-first, lazy GBFS h^FF, "
                    "A* LM-cut), pyperplan (GBFS h^FF) and Fast Downward (lama-first, "
                    "astar(lmcut())), validate every plan, and write a Markdown table and a "
                    "PNG plot.")
    parser.add_argument("--quick", action="store_true",
                        help="small run for development: blocksworld 6 and 10 blocks, seed 1, "
                             "one instance per other domain, 4 tabletop problems, 20 s limit")
    parser.add_argument("--sizes", type=int, nargs="+", default=None,
                        help="blocksworld sizes (default 6 10 15 20 30 50)")
    parser.add_argument("--seeds", type=int, nargs="+", default=None,
                        help="blocksworld seeds (default 1 2 3)")
    parser.add_argument("--time-limit", type=float, default=None,
                        help="wall-clock limit per run in seconds (default 60, 20 with --quick)")
    parser.add_argument("--memory-limit", type=int, default=4096,
                        help="address-space limit per run in MiB (default 4096)")
    parser.add_argument("--tools", nargs="+", choices=list(TOOLS), default=list(TOOLS),
                        help="which planners to run (default: all)")
    parser.add_argument("--families", nargs="+", default=["blocksworld", "ipc", "tabletop"],
                        choices=["blocksworld", "ipc", "tabletop"],
                        help="which instance sets (default: all)")
    parser.add_argument("--out", type=Path, default=REPO / "docs",
                        help="folder for planner_benchmark.md / .png (default docs/)")
    args = parser.parse_args(argv)
    sizes = args.sizes or ([6, 10] if args.quick else [6, 10, 15, 20, 30, 50])
    seeds = args.seeds or ([1] if args.quick else [1, 2, 3])
    if args.time_limit is None:
        args.time_limit = 20.0 if args.quick else 60.0
    if "blocksworld" not in args.families:
        sizes = []
    ipc = (IPC_SIZES_QUICK if args.quick else IPC_SIZES) if "ipc" in args.families else {}
    if any(t.startswith("ours") for t in args.tools) and not (REPO / "planner" /
                                                                "__main__.py").is_file():
        parser.error("planner/__main__.py does not exist yet: pass --tools with the peers only")
    args.out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    env_line, env_loads = _environment(), os.getloadavg()
    validators = Validators()
    if validators.project is None:
        print("planner.validate_files not importable: validating with the pddlpy simulation only")
    results: list[Result] = []
    with tempfile.TemporaryDirectory(prefix="bench-instances-") as tmp:
        instances = make_instances(sizes, seeds, ipc, "tabletop" in args.families, Path(tmp))
        if args.quick:
            keep = {"stack_blocks", "close_jar", "pour_from_cup_to_cup", "compose_kitchen"}
            instances = [i for i in instances if i.family != "tabletop" or i.name in keep]
        for inst in instances:
            for name in args.tools:
                tool = TOOLS[name]
                blocked = [r.instance.size for r in results if r.tool == name
                           and r.instance.family == inst.family
                           and r.instance.size < inst.size and r.status == "timeout"]
                blocked = [s for s in blocked if all(
                    r.status == "timeout" for r in results if r.tool == name
                    and r.instance.family == inst.family and r.instance.size == s)]
                protected = (inst.family == "blocksworld" and 10 <= inst.size <= 30
                             and name in ("pyperplan-gbf-hff", "ours-lazy-ff"))  # the targets
                smallest = min(i.size for i in instances if i.family == inst.family)
                if tool.optimal and inst.family in ipc and inst.size > smallest:
                    continue
                if blocked and not protected:
                    res = Result(inst, name, "skipped", args.time_limit,
                                 message=f"timed out on every {inst.family} of size "
                                         f"{min(blocked)}")
                else:
                    res = run_tool(tool, inst, args.time_limit, args.memory_limit, validators)
                results.append(res)
                print(f"{inst.name:32s} {name:18s} {res.status:12s} {_fmt_time(res):>7s} s  "
                      f"expanded {res.expanded}  length {res.plan_length}  valid {res.valid}"
                      f"{'  ' + res.message if res.message else ''}", flush=True)
        tab = [i for i in instances if i.family == "tabletop"]
        api_times, api_note = ({}, "")
        if tab and any(t.startswith("ours") for t in args.tools):
            api_times, api_note = time_api(tab, args.time_limit * 2)
    summary = summarize(results, args.time_limit, api_times, api_note)
    summary.append(f"- Validator disagreements: {len(validators.disagreements)}" +
                   "".join(f"\n  - {x}" for x in validators.disagreements))
    if validators.notes:
        summary.append("- planner.validate_files could not check (the pddlpy simulation did): " +
                       "".join(f"\n  - {k}: {v}" for k, v in validators.notes.items()))
    elapsed = time.perf_counter() - t_start
    if any(r.instance.family == "blocksworld" for r in results):
        write_plot(results, args.time_limit, args.out / "planner_benchmark.png")
    write_markdown(results, summary, args, env_line, env_loads, args.out / "planner_benchmark.md",
                   "planner_benchmark.png", elapsed)
    print("\n".join(summary))
    print(f"wrote {args.out / 'planner_benchmark.md'} and {args.out / 'planner_benchmark.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

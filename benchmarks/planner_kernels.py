"""Where the planner's time goes: Python vs numba kernels, per call, on one large task.

Measures, on a seeded blocksworld instance (default 50 blocks, 5,100 operators):
  - reading PDDL: the regex scanner vs pddlpy's ANTLR lexer (tabletop domain + problem);
  - the fixed cost of switching to the kernels (numpy + numba import, cache load);
  - per call, Python vs kernel: successor generation, h^add exploration, h^FF (+ preferred
    operators), LM-cut, over states met by a lazy GBFS h^FF search;
and writes a Markdown table (default docs/planner_kernels.md).

    python benchmarks/planner_kernels.py [--blocks 50] [--seed 1] [--states 200] [--out F]
"""
from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def _per_call(fn, items, repeat: int = 3) -> float:
    """Best-of-``repeat`` mean seconds per call of ``fn(item)`` over ``items``."""
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        for x in items:
            fn(x)
        best = min(best, (time.perf_counter() - t) / len(items))
    return best


def _switch_cost() -> dict[str, float]:
    """numpy + numba import and kernel cache load, in a fresh interpreter."""
    code = ("import time; t=time.perf_counter(); import numpy; t1=time.perf_counter(); import numba;"
            " t2=time.perf_counter(); import planner.kernels as k; t3=time.perf_counter(); k.warm();"
            " t4=time.perf_counter(); print(t1-t, t2-t1, t3-t2, t4-t3)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO,
                         check=True).stdout.split()
    keys = ("numpy import", "numba import", "kernel module import", "first calls (cache load, all kernels)")
    return dict(zip(keys, map(float, out)))


def _cold_lexing() -> tuple[float, float]:
    """Seconds for a fresh interpreter to import and run each tokeniser once on the tabletop files."""
    code = ("import time, pathlib; from planner.pddl import DOMAINS_DIR; d = pathlib.Path(DOMAINS_DIR);"
            " texts = [(d / 'tabletop.pddl').read_text(), (d / 'tabletop' / 'compose_kitchen.pddl').read_text()];"
            " t = time.perf_counter(); from antlr4 import CommonTokenStream, InputStream;"
            " from pddlpy.pddlLexer import pddlLexer\n"
            "for x in texts:\n s = CommonTokenStream(pddlLexer(InputStream(x))); s.fill()\n"
            "t1 = time.perf_counter(); from planner.pddl import tokens\n"
            "for x in texts: list(tokens(x))\n"
            "print(t1 - t, time.perf_counter() - t1)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO,
                         check=True).stdout.split()
    return float(out[0]), float(out[1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--blocks", type=int, default=50)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--states", type=int, default=200, help="states to time each call on")
    ap.add_argument("--out", type=Path, default=REPO / "docs" / "planner_kernels.md")
    args = ap.parse_args(argv)

    from antlr4 import CommonTokenStream, InputStream
    from pddlpy.pddlLexer import pddlLexer

    from planner.instantiate import instantiate
    from planner.heuristics.lmcut import LMCut
    from planner.heuristics.relaxation import FFHeuristic, RelaxedTask
    from planner.ipc.generate import domain_path, generate
    from planner.kernels import Kernels, LMCutKernels, SuccessorKernel
    from planner.pddl import DOMAINS_DIR, parse_domain_text, parse_problem_text, tokens
    from planner.search import LimitReached, Limits, lazy_greedy_search
    from planner.task import bits

    rows: list[tuple[str, str, str, str]] = []
    # -- reading PDDL ------------------------------------------------------------------------
    texts = [(Path(DOMAINS_DIR) / "tabletop.pddl").read_text(),
             (Path(DOMAINS_DIR) / "tabletop" / "compose_kitchen.pddl").read_text()]

    def antlr(text):
        s = CommonTokenStream(pddlLexer(InputStream(text)))
        s.fill()
        return s.tokens

    n_tok = sum(len(list(tokens(t))) for t in texts)
    t_antlr = _per_call(lambda t: antlr(t), texts) * len(texts)
    t_scan = _per_call(lambda t: list(tokens(t)), texts) * len(texts)
    cold_antlr, cold_scan = _cold_lexing()
    rows.append((f"tokenise tabletop domain + problem ({n_tok} tokens), fresh process (import + first use)",
                 f"{cold_antlr * 1e3:.1f} ms (pddlpy's ANTLR lexer)", f"{cold_scan * 1e3:.2f} ms (regex scanner)",
                 f"{cold_antlr / cold_scan:.0f}x"))
    rows.append(("the same, warm (repeated in one process)", f"{t_antlr * 1e3:.1f} ms",
                 f"{t_scan * 1e3:.2f} ms", f"{t_antlr / t_scan:.0f}x"))

    # -- a large task and states from a real search ----------------------------------------
    dom_text = domain_path("blocksworld").read_text()
    d = parse_domain_text(dom_text)
    p = parse_problem_text(generate("blocksworld", args.blocks, args.seed), d)
    task = instantiate(d, p)
    states: list[int] = []
    ff_probe = FFHeuristic(task, compiled=True)
    orig = ff_probe.evaluate

    def record(state, atoms, applicable=None):
        if len(states) >= args.states:
            raise LimitReached("time")
        states.append(state)
        return orig(state, atoms, applicable)

    ff_probe.evaluate = record
    try:
        lazy_greedy_search(task, [ff_probe], limits=Limits())
    except LimitReached:
        pass
    atoms_of = {s: bits(s) for s in states}
    app_of = {s: task.applicable(s, atoms_of[s]) for s in states}
    relaxed = RelaxedTask(task)
    k = Kernels(relaxed)
    succ = SuccessorKernel(task)
    ff_py = FFHeuristic(task, compiled=False)
    lm_py, lm_k = LMCut(task, compiled=False), LMCutKernels(LMCut(task, compiled=False))
    py_task = instantiate(d, p)   # a fresh task: its successor generator is still in Python
    size = f"{args.blocks} blocks: {len(task.atoms)} atoms, {len(task.operators)} operators"

    def pair(label, py, kern, items):
        kern(items[0])
        a, b = _per_call(py, items), _per_call(kern, items)
        rows.append((label, f"{a * 1e6:.0f} us", f"{b * 1e6:.0f} us", f"{a / b:.1f}x"))

    pair("successor generation", lambda s: py_task.applicable(s, atoms_of[s]),
         lambda s: succ.applicable(atoms_of[s]), states)
    pair("h^add exploration", lambda s: relaxed.explore(atoms_of[s], True, True),
         lambda s: k.explore(atoms_of[s], True), states)
    pair("h^FF + preferred operators", lambda s: ff_py.evaluate(s, atoms_of[s], app_of[s]),
         lambda s: k.ff(atoms_of[s], app_of[s]), states)
    few = states[: max(5, len(states) // 20)]
    pair("LM-cut", lambda s: lm_py.evaluate(s, atoms_of[s]), lambda s: lm_k.value(atoms_of[s]), few)

    switch = _switch_cost()
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next((l.split(":", 1)[1].strip() for l in f if l.startswith("model name")), cpu)
    except OSError:
        pass
    lines = [
        "# Planner: Python vs numba kernels", "",
        f"Written by `benchmarks/planner_kernels.py --blocks {args.blocks} --seed {args.seed} "
        f"--states {args.states}` on {time.strftime('%Y-%m-%d')}; {cpu}, {os.cpu_count()} cores, "
        f"Python {platform.python_version()}, load average {os.getloadavg()[0]:.2f}.", "",
        f"Per call, best of 3 passes over {len(states)} states met by lazy GBFS h^FF on blocksworld "
        f"{size} (LM-cut: {len(few)} states). Kernel and Python results are identical "
        "(tests/planner/test_compiled.py).", "",
        "| work | Python | kernel | speed-up |", "|---|---|---|---|",
        *[f"| {a} | {b} | {c} | {e} |" for a, b, c, e in rows], "",
        "Fixed cost of switching to the kernels, paid once per process (fresh interpreter, "
        "numba's cache already filled by `./tampil setup`):", "",
        "| step | seconds |", "|---|---|",
        *[f"| {key} | {v:.3f} |" for key, v in switch.items()], "",
        "This is why every hot loop starts in Python and switches after 0.3 s of Python time "
        "(`planner/warmup.py`): small tasks finish before the switch would pay off.", ""]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_suffix(".tmp")
    tmp.write_text("\n".join(lines))
    os.replace(tmp, args.out)
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Search engines: eager best-first (greedy, A*, weighted A*) and lazy greedy best-first search.

Lazy search is Fast Downward's ``lazy_greedy``: successors are queued with their parent's
heuristic value and evaluated only when taken from the open list (deferred evaluation); with
preferred operators each heuristic gets a second queue for the successors its preferred
operators lead to, the queues alternate, and a preferred queue is boosted whenever a heuristic
reaches a new best value. ``lama-first`` is lazy greedy over [ff, landmark] with ff's preferred
operators (as Fast Downward's, whose landmark_sum has pref=false there).
"""
from __future__ import annotations

import functools
import gc
import itertools
import resource
import time
from array import array
from dataclasses import dataclass, field
from heapq import heappop, heappush

from .heuristics import Heuristic
from .task import Task, bits


@dataclass
class SearchStats:
    expanded: int = 0
    generated: int = 0
    evaluated: int = 0
    dead_ends: int = 0
    reopened: int = 0
    search_time: float = 0.0


class LimitReached(Exception):
    def __init__(self, kind: str) -> None:  # "time" or "memory"
        super().__init__(kind)
        self.kind = kind
        self.stats: SearchStats | None = None   # filled in by the search that hit the limit


@dataclass
class Limits:
    """Time (seconds, from ``start``) and memory (peak resident MB of this process) limits."""

    time_limit: float | None = None
    memory_limit_mb: float | None = None
    start: float = field(default_factory=time.perf_counter)

    _calls: int = field(default=0, init=False, repr=False)

    def check(self) -> None:
        """Raise `LimitReached` when over a limit (memory is looked at every 64th call)."""
        if self.time_limit is not None and time.perf_counter() - self.start > self.time_limit:
            raise LimitReached("time")
        self._calls += 1
        if self.memory_limit_mb is not None and self._calls % 64 == 0:
            peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
            if peak_mb > self.memory_limit_mb:
                raise LimitReached("memory")


def _without_gc(search):
    """Run ``search`` with the cyclic garbage collector paused.

    Search creates no reference cycles, and the collector's passes over hundreds of thousands of
    queue entries cost about 8% of a long search.
    """
    @functools.wraps(search)
    def run(*args, **kwargs):
        enabled = gc.isenabled()
        gc.disable()
        try:
            return search(*args, **kwargs)
        finally:
            if enabled:
                gc.enable()
    return run


def _extract(parents: dict, state: int) -> list[int]:
    plan = []
    while True:
        entry = parents[state]
        if entry is None:
            break
        state, op = entry
        plan.append(op)
    plan.reverse()
    return plan


def _evaluate(heuristics: list[Heuristic], state: int, atoms: list[int], applicable, stats,
              preferring=None):
    """(values or None for a dead end, preferred operators of the heuristics in ``preferring``)."""
    stats.evaluated += 1
    values = []
    preferred: set[int] = set()
    for h in heuristics:
        wants = applicable is not None and (preferring is None or h in preferring)
        v, pref = h.evaluate(state, atoms, applicable if wants else None)
        if v is None:
            return None, preferred
        values.append(v)
        preferred.update(pref)
    return values, preferred


@_without_gc
def eager_search(task: Task, heuristic: Heuristic, kind: str = "astar", weight: float = 1.0,
                 limits: Limits | None = None) -> tuple[list[int] | None, SearchStats]:
    """Best-first search evaluating states when generated.

    kind: "astar" (f = g + h, reopening), "wastar" (f = g + weight * h, reopening) or
    "greedy" (f = h, no reopening). Returns (operator ids or None if unsolvable, stats).
    """
    limits = limits or Limits()
    stats = SearchStats()
    t0 = time.perf_counter()
    ops = task.operators
    greedy = kind == "greedy"
    w = 1.0 if kind == "astar" else weight
    tie = itertools.count()
    s0 = task.init
    heuristic.notify(None, None, s0)
    h0, _ = heuristic.evaluate(s0, bits(s0))
    stats.evaluated += 1
    if h0 is None:
        stats.search_time = time.perf_counter() - t0
        return None, stats
    parents: dict[int, tuple[int, int] | None] = {s0: None}
    g_of: dict[int, int] = {s0: 0}
    h_of: dict[int, int | None] = {s0: h0}
    open_: list = [(h0 if greedy else w * h0, h0, next(tie), 0, s0)]
    closed: set[int] = set()
    try:
        while open_:
            _, _, _, g, s = heappop(open_)
            if g > g_of[s] or (greedy and s in closed):
                continue
            if s in closed:
                stats.reopened += 1
            closed.add(s)
            if task.is_goal(s):
                return _extract(parents, s), stats
            stats.expanded += 1
            limits.check()
            atoms = bits(s)
            for o in task.applicable(s, atoms):
                op = ops[o]
                t = (s & op.keep_mask) | op.add_mask
                ng = g + op.cost
                stats.generated += 1
                old = g_of.get(t)
                if old is not None and (greedy or ng >= old):
                    continue
                g_of[t] = ng
                parents[t] = (s, o)
                if heuristic.path_dependent:
                    heuristic.notify(s, o, t)
                if t in h_of and not heuristic.path_dependent:
                    ht = h_of[t]
                else:
                    ht, _ = heuristic.evaluate(t, bits(t))
                    stats.evaluated += 1
                    h_of[t] = ht
                if ht is None:
                    stats.dead_ends += 1
                    continue
                if greedy and task.is_goal(t):
                    return _extract(parents, t), stats
                heappush(open_, (ht if greedy else ng + w * ht, ht, next(tie), ng, t))
        return None, stats
    except LimitReached as e:
        e.stats = stats
        raise
    finally:
        stats.search_time = time.perf_counter() - t0


@_without_gc
def lazy_greedy_search(task: Task, heuristics: list[Heuristic], preferred: bool = True,
                       boost: int = 1000, limits: Limits | None = None,
                       preferring: list[Heuristic] | None = None
                       ) -> tuple[list[int] | None, SearchStats]:
    """Greedy best-first search with deferred evaluation, alternating over the heuristics' queues.

    ``preferring``: the heuristics whose preferred operators are used (default: all of them).
    Unlike Fast Downward, successors are goal-tested when generated: a goal one step away ends
    the search at once (shorter plans for the robot, never more work).
    A queue entry is one int, ``h << 40 | k``, where k numbers the successor (parent state in
    ``parent_of[k]``, operator in ``op_of[k]``): ordered by h, then first come first served, and
    about a third of the memory of a tuple entry (large branching factors fill the queues fast).
    """
    limits = limits or Limits()
    stats = SearchStats()
    t0 = time.perf_counter()
    ops = task.operators
    use_pref = preferred and any(h.has_preferred for h in (heuristics if preferring is None else preferring))
    n_h = len(heuristics)
    # queues: one regular per heuristic, then one preferred per heuristic
    queues: list[list[int]] = [[] for _ in range(n_h * (2 if use_pref else 1))]
    priority = [0] * len(queues)
    best = [None] * n_h
    closed: dict[int, tuple[int, int] | None] = {}
    path_dep = [h for h in heuristics if h.path_dependent]
    parent_of: list[int] = []
    op_of = array("l")
    finishes = [bool(op.add_mask & task.goal_mask) for op in ops]
    mask = (1 << 40) - 1

    parent, o = None, None   # the initial state first
    try:
        while True:
            if parent is None:
                s = task.init
            else:
                op = ops[o]
                s = (parent & op.keep_mask) | op.add_mask
            if s not in closed:
                closed[s] = None if parent is None else (parent, o)
                for h in path_dep:
                    h.notify(parent, o, s)
                if task.is_goal(s):
                    return _extract(closed, s), stats
                atoms = bits(s)
                applicable = task.applicable(s, atoms)
                values, pref = _evaluate(heuristics, s, atoms, applicable if use_pref else None,
                                         stats, preferring)
                limits.check()
                if values is None:
                    stats.dead_ends += 1
                else:
                    stats.expanded += 1
                    improved = False
                    for i, v in enumerate(values):
                        if best[i] is None or v < best[i]:
                            best[i] = v
                            improved = True
                    if improved and use_pref and stats.expanded > 1:
                        for i in range(n_h, 2 * n_h):
                            priority[i] -= boost
                    stats.generated += len(applicable)
                    # a successor that is a goal ends the search now, not when it is dequeued
                    # (only operators adding a goal atom can complete the goal)
                    for x in applicable:
                        if finishes[x]:
                            t = (s & ops[x].keep_mask) | ops[x].add_mask
                            if task.is_goal(t) and t not in closed:
                                closed[t] = (s, x)
                                return _extract(closed, t), stats
                    # preferred successors first within equal keys (FD's successor order)
                    order = sorted(applicable, key=lambda x: x not in pref) if pref else applicable
                    keys = [v << 40 for v in values]
                    k = len(op_of)
                    op_of.extend(order)
                    parent_of.extend([s] * len(order))
                    for x in order:
                        for i in range(n_h):
                            heappush(queues[i], keys[i] | k)
                            if use_pref and x in pref:
                                heappush(queues[n_h + i], keys[i] | k)
                        k += 1
            qi = -1
            for i, q in enumerate(queues):
                if q and (qi < 0 or priority[i] < priority[qi]):
                    qi = i
            if qi < 0:
                return None, stats
            priority[qi] += 1
            k = heappop(queues[qi]) & mask
            parent, o = parent_of[k], op_of[k]
    except LimitReached as e:
        e.stats = stats
        raise
    finally:
        stats.search_time = time.perf_counter() - t0

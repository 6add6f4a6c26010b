"""Delete-relaxation heuristics: h^max, h^add and h^FF over one shared exploration.

The relaxed task is kept as flat lists built once (precondition counts, operators by
precondition, add lists, costs). An evaluation copies three template lists (C-level copies) and
runs a Dijkstra exploration over atoms with per-operator unsatisfied-precondition counters; it
stops as soon as every goal atom's cost is final.
"""
from __future__ import annotations

from heapq import heapify, heappop, heappush
from time import perf_counter

from ..task import Task
from ..warmup import WarmUp
from .base import Heuristic

INF = float("inf")


class RelaxedTask:
    """The delete relaxation of a task in flat integer arrays."""

    def __init__(self, task: Task) -> None:
        n = len(task.atoms)
        ops = task.operators
        self.n_atoms = n
        self.pre = [op.pre for op in ops]
        self.add = [op.add for op in ops]
        self.cost = [op.cost for op in ops]
        self.n_pre = [len(op.pre) for op in ops]
        self.pre_of: list[list[int]] = [[] for _ in range(n)]
        self.achievers: list[list[int]] = [[] for _ in range(n)]
        for i, op in enumerate(ops):
            for p in op.pre:
                self.pre_of[p].append(i)
            for a in op.add:
                self.achievers[a].append(i)
        self.no_pre = [i for i, op in enumerate(ops) if not op.pre]
        self.goal = task.goal
        self._inf_atoms = [INF] * n
        self._zero_ops = [0] * len(ops)
        self._none_atoms = [-1] * n
        self.unit_cost = task.unit_cost
        self._goal_flags = [False] * n
        for g in self.goal:
            self._goal_flags[g] = True
        self._n_goals = sum(self._goal_flags)

    def reachable(self, atoms, excluded_ops=frozenset()) -> list[bool]:
        """Atoms reachable in the relaxation from ``atoms`` without the excluded operators."""
        reached = [False] * self.n_atoms
        remaining = self.n_pre[:]
        stack = list(atoms)
        for a in stack:
            reached[a] = True
        for o in self.no_pre:
            if o not in excluded_ops:
                for b in self.add[o]:
                    if not reached[b]:
                        reached[b] = True
                        stack.append(b)
        pre_of, add = self.pre_of, self.add
        while stack:
            a = stack.pop()
            for o in pre_of[a]:
                remaining[o] -= 1
                if remaining[o] == 0 and o not in excluded_ops:
                    for b in add[o]:
                        if not reached[b]:
                            reached[b] = True
                            stack.append(b)
        return reached

    def explore(self, atoms, additive: bool, want_supporters: bool):
        """Relaxed costs of atoms (h^add if additive else h^max) from the true atoms.

        Returns (cost per atom, supporter per atom or None). Costs of atoms not needed to settle
        the goals may be left at infinity or unsettled.
        """
        if self.unit_cost:
            return self._explore_unit(atoms, additive, want_supporters)
        cost = self._inf_atoms[:]
        acc = self._zero_ops[:]
        remaining = self.n_pre[:]
        supp = self._none_atoms[:] if want_supporters else None
        opc = self.cost
        heap = [(0, a) for a in atoms]
        heapify(heap)
        for a in atoms:
            cost[a] = 0
        add_of, pre_of = self.add, self.pre_of
        for o in self.no_pre:
            c = opc[o]
            for b in add_of[o]:
                if c < cost[b]:
                    cost[b] = c
                    if supp is not None:
                        supp[b] = o
                    heappush(heap, (c, b))
        is_goal = self._goal_flags
        goals_left = self._n_goals
        while heap:
            c, a = heappop(heap)
            if c > cost[a]:
                continue
            if is_goal[a]:
                goals_left -= 1
                if goals_left == 0:
                    break
            for o in pre_of[a]:
                if additive:
                    acc[o] += c
                elif c > acc[o]:
                    acc[o] = c
                remaining[o] -= 1
                if remaining[o] == 0:
                    nc = acc[o] + opc[o]
                    for b in add_of[o]:
                        if nc < cost[b]:
                            cost[b] = nc
                            if supp is not None:
                                supp[b] = o
                            heappush(heap, (nc, b))
        return cost, supp

    def _explore_unit(self, atoms, additive: bool, want_supporters: bool):
        """`explore` for unit costs: a bucket queue instead of a heap (costs are small ints)."""
        cost = self._inf_atoms[:]
        acc = self._zero_ops[:]
        remaining = self.n_pre[:]
        supp = self._none_atoms[:]
        add_of, pre_of = self.add, self.pre_of
        first = list(atoms)
        for a in first:
            cost[a] = 0
        buckets = [first, []]
        for o in self.no_pre:
            for b in add_of[o]:
                if cost[b] > 1:
                    cost[b] = 1
                    supp[b] = o
                    buckets[1].append(b)
        goals_left = self._n_goals
        is_goal = self._goal_flags
        for c, bucket in enumerate(buckets):   # buckets grows while we walk it
            for a in bucket:
                if cost[a] != c:
                    continue
                if is_goal[a]:
                    goals_left -= 1
                    if not goals_left:
                        return cost, supp
                for o in pre_of[a]:
                    if additive:
                        acc[o] += c
                    elif c > acc[o]:
                        acc[o] = c
                    remaining[o] -= 1
                    if not remaining[o]:
                        nc = acc[o] + 1
                        for b in add_of[o]:
                            if nc < cost[b]:
                                cost[b] = nc
                                supp[b] = o
                                try:
                                    buckets[nc].append(b)
                                except IndexError:
                                    buckets.extend([] for _ in range(nc + 1 - len(buckets)))
                                    buckets[nc].append(b)
        return cost, supp


class _RelaxationHeuristic(WarmUp, Heuristic):
    """Shared set-up: the relaxed task; `kernels.Kernels` once it pays (`planner.warmup`)."""

    def __init__(self, task: Task, compiled: bool | None = None) -> None:
        super().__init__(task)
        self._init_warmup(compiled)
        self.relaxed = RelaxedTask(task)
        if compiled:
            self._compile()

    def _kernels(self):
        from ..kernels import Kernels
        return Kernels(self.relaxed)


class MaxHeuristic(_RelaxationHeuristic):
    name = "hmax"
    admissible = True

    def evaluate(self, state, atoms, applicable=None):
        if self.kernels is not None:
            return self.kernels.value(atoms, False), []
        t0 = perf_counter()
        cost, _ = self.relaxed.explore(atoms, False, False)
        h = max((cost[g] for g in self.task.goal), default=0)
        self._timed(t0)
        return (None if h == INF else int(h)), []


class AdditiveHeuristic(_RelaxationHeuristic):
    name = "hadd"

    def evaluate(self, state, atoms, applicable=None):
        if self.kernels is not None:
            return self.kernels.value(atoms, True), []
        t0 = perf_counter()
        cost, _ = self.relaxed.explore(atoms, True, False)
        h = sum(cost[g] for g in self.task.goal)
        self._timed(t0)
        return (None if h == INF else int(h)), []


class FFHeuristic(_RelaxationHeuristic):
    """Cost of a relaxed plan read off the h^add best supporters (as Fast Downward's ``ff()``).

    Preferred operators: the relaxed plan's operators that are applicable in the state.
    """

    name = "ff"
    has_preferred = True

    def __init__(self, task: Task, compiled: bool | None = None) -> None:
        super().__init__(task, compiled)
        self._marked = [False] * len(task.atoms)

    def evaluate(self, state, atoms, applicable=None):
        if self.kernels is not None:
            return self.kernels.ff(atoms, applicable)
        t0 = perf_counter()
        result = self._evaluate(atoms, applicable)
        self._timed(t0)
        return result

    def _evaluate(self, atoms, applicable):
        r = self.relaxed
        cost, supp = r.explore(atoms, True, True)
        for g in self.task.goal:
            if cost[g] == INF:
                return None, []
        marked = self._marked[:]
        plan_ops = set()
        stack = [g for g in self.task.goal]
        pre, opcost = r.pre, r.cost
        h = 0
        while stack:
            a = stack.pop()
            if marked[a]:
                continue
            marked[a] = True
            if cost[a] == 0 and supp[a] < 0:
                continue  # true in the state
            o = supp[a]
            if o in plan_ops:
                continue
            plan_ops.add(o)
            h += opcost[o]
            for p in pre[o]:
                if not marked[p]:
                    stack.append(p)
        preferred = []
        if applicable is not None and plan_ops:
            preferred = [o for o in applicable if o in plan_ops]
        return h, preferred

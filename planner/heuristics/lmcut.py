"""LM-cut (Helmert and Domshlak 2009): an admissible sum of disjoint action landmarks.

Each round computes h^max under the current (reduced) operator costs, fixes one precondition
choice per operator (one with maximal h^max), finds the goal zone (atoms from which the goal is
reached through zero-cost operators in the justification graph) and the cut (operators leading
from the part reachable from the state, without entering the goal zone, into the goal zone).
The cheapest cut operator's cost is added to h and subtracted from every cut operator.
"""
from __future__ import annotations

from heapq import heapify, heappop, heappush
from time import perf_counter

from ..task import Task
from ..warmup import WarmUp
from .base import Heuristic
from .relaxation import INF


class LMCut(WarmUp, Heuristic):
    name = "lmcut"
    admissible = True

    def __init__(self, task: Task, compiled: bool | None = None) -> None:
        super().__init__(task)
        self._init_warmup(compiled)
        n, ops = len(task.atoms), task.operators
        # two artificial atoms: START (precondition of operators without one) and GOAL,
        # and one artificial goal operator (pre: the goals, add: GOAL, cost 0)
        self.START, self.GOAL = n, n + 1
        self.n = n + 2
        self.pre = [op.pre if op.pre else (self.START,) for op in ops] + [task.goal or (self.START,)]
        self.add = [op.add for op in ops] + [(self.GOAL,)]
        self.base_cost = [op.cost for op in ops] + [0]
        self.n_ops = len(self.pre)
        self.pre_of: list[list[int]] = [[] for _ in range(self.n)]
        self.achievers: list[list[int]] = [[] for _ in range(self.n)]
        for o in range(self.n_ops):
            for p in self.pre[o]:
                self.pre_of[p].append(o)
            for a in self.add[o]:
                self.achievers[a].append(o)
        if compiled:
            self._compile()

    def _kernels(self):
        from ..kernels import LMCutKernels
        return LMCutKernels(self)

    def _hmax(self, atoms, opc):
        cost = [INF] * self.n
        acc = [0] * self.n_ops
        pcf = [-1] * self.n_ops
        remaining = [len(p) for p in self.pre]
        heap = [(0, a) for a in atoms]
        heap.append((0, self.START))
        heapify(heap)
        for _, a in heap:
            cost[a] = 0
        pre_of, add = self.pre_of, self.add
        while heap:
            c, a = heappop(heap)
            if c > cost[a]:
                continue
            for o in pre_of[a]:
                remaining[o] -= 1
                if c >= acc[o]:
                    acc[o] = c
                    pcf[o] = a  # the last precondition settled has maximal h^max
                if remaining[o] == 0:
                    nc = c + opc[o]
                    for b in add[o]:
                        if nc < cost[b]:
                            cost[b] = nc
                            heappush(heap, (nc, b))
        return cost, pcf, remaining

    def evaluate(self, state, atoms, applicable=None):
        if self.kernels is not None:
            return self.kernels.value(atoms), []
        t0 = perf_counter()
        h = self._value(atoms)
        self._timed(t0)
        return h, []

    def _value(self, atoms):
        opc = self.base_cost[:]
        h = 0
        start_atoms = list(atoms)
        while True:
            cost, pcf, remaining = self._hmax(start_atoms, opc)
            if cost[self.GOAL] == INF:
                return None if h == 0 else h
            if cost[self.GOAL] == 0:
                return h
            # goal zone: backwards from GOAL along zero-cost operators' precondition choices
            zone = [False] * self.n
            zone[self.GOAL] = True
            stack = [self.GOAL]
            while stack:
                a = stack.pop()
                for o in self.achievers[a]:
                    if remaining[o] == 0 and opc[o] == 0:
                        p = pcf[o]
                        if not zone[p]:
                            zone[p] = True
                            stack.append(p)
            # forward from the state without entering the zone; the cut leads into it
            seen = [False] * self.n
            stack = list(start_atoms) + [self.START]
            for a in stack:
                seen[a] = True
            cut = []
            in_cut = set()
            while stack:
                a = stack.pop()
                for o in self.pre_of[a]:
                    if pcf[o] != a or remaining[o] != 0:
                        continue
                    for b in self.add[o]:
                        if zone[b]:
                            if o not in in_cut:
                                in_cut.add(o)
                                cut.append(o)
                        elif not seen[b]:
                            seen[b] = True
                            stack.append(b)
            m = min(opc[o] for o in cut)
            h += m
            for o in cut:
                opc[o] -= m

"""Landmarks and the landmark-count heuristic of LAMA.

Landmarks (atoms every plan makes true at some point) are found by back-chaining from the goals
(the core of Richter, Helmert and Westphal's method): the first achievers of a landmark ``p`` are
its achievers that are relaxed-reachable without ever making ``p`` true; the preconditions all of
them share are landmarks too, ordered greedy-necessarily before ``p``.

The heuristic (path-dependent, as in LAMA) keeps for each state the set of landmarks reached on
the path to it; a landmark is reached when it is true and all landmarks ordered before it were
reached. h = landmarks not yet reached + reached ones that are required again (a false goal, or
a false landmark greedy-necessary for one not yet reached). Preferred operators: applicable
operators that achieve a landmark that is next (not reached, all its predecessors reached).
"""
from __future__ import annotations

from ..task import Task, bits
from .base import Heuristic
from .relaxation import RelaxedTask


class LandmarkGraph:
    def __init__(self, task: Task) -> None:
        relaxed = RelaxedTask(task)
        init_atoms = bits(task.init)
        init_set = set(init_atoms)
        self.landmarks: list[int] = []
        self.parents: dict[int, set[int]] = {}   # landmark -> landmarks greedy-necessary before it
        queue = list(task.goal)
        found = set(queue)
        while queue:
            p = queue.pop()
            self.landmarks.append(p)
            self.parents.setdefault(p, set())
            if p in init_set:
                continue
            achievers = relaxed.achievers[p]
            reach = relaxed.reachable(init_atoms, excluded_ops=frozenset(achievers))
            first = [o for o in achievers if all(reach[q] for q in relaxed.pre[o])]
            if not first:
                continue
            shared = set(relaxed.pre[first[0]])
            for o in first[1:]:
                shared &= set(relaxed.pre[o])
                if not shared:
                    break
            for q in shared:
                if q == p:
                    continue
                self.parents[p].add(q)
                if q not in found:
                    found.add(q)
                    queue.append(q)
        self.landmarks.sort()


class LandmarkCount(Heuristic):
    name = "landmark"
    path_dependent = True
    has_preferred = True

    def __init__(self, task: Task) -> None:
        super().__init__(task)
        self.graph = LandmarkGraph(task)
        lm = self.graph.landmarks
        self.lm_mask = 0
        for p in lm:
            self.lm_mask |= 1 << p
        n = len(task.atoms)
        # per atom id: the landmarks ordered before it, and those it is ordered before
        # ("required again": a reached false landmark q is needed if it is greedy-necessary
        # before some landmark that is not reached yet)
        self.parent_mask = [0] * n
        self.children_mask = [0] * n
        for p, qs in self.graph.parents.items():
            for q in qs:
                self.parent_mask[p] |= 1 << q
                self.children_mask[q] |= 1 << p
        self.goal_mask = task.goal_mask
        self.reached: dict[int, int] = {}
        self.lm_adds = [op.add_mask & self.lm_mask for op in task.operators]

    def _progress(self, reached_before: int, state: int) -> int:
        new = state & self.lm_mask & ~reached_before
        reached = reached_before
        while new:
            low = new & -new
            p = low.bit_length() - 1
            new ^= low
            pm = self.parent_mask[p]
            if pm & reached_before == pm:
                reached |= low
        return reached

    def notify(self, parent, op, child):
        if parent is None:
            # initial state: every true landmark counts as reached
            r = child & self.lm_mask
        else:
            r = self._progress(self.reached.get(parent, 0), child)
        old = self.reached.get(child)
        self.reached[child] = r if old is None else (old & r)

    def evaluate(self, state, atoms, applicable=None):
        r = self.reached.get(state)
        if r is None:
            self.notify(None, None, state)
            r = self.reached[state]
        unreached = self.lm_mask & ~r
        false_reached = r & ~state
        needed = false_reached & self.goal_mask
        rest = false_reached & ~needed
        children = self.children_mask
        while rest:
            low = rest & -rest
            rest ^= low
            if children[low.bit_length() - 1] & unreached:
                needed |= low
        h = unreached.bit_count() + needed.bit_count()
        preferred = []
        if applicable is not None and h:
            # operators achieving a "next" landmark: not reached, every predecessor reached
            parents, lm_adds = self.parent_mask, self.lm_adds
            for o in applicable:
                cand = lm_adds[o] & unreached
                while cand:
                    low = cand & -cand
                    cand ^= low
                    pm = parents[low.bit_length() - 1]
                    if pm & r == pm:
                        preferred.append(o)
                        break
        return h, preferred

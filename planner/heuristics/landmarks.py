"""Landmarks and the landmark-count heuristic of LAMA.

Landmarks (atoms every plan makes true at some point) are found by back-chaining from the goals
(the core of Richter, Helmert and Westphal's method): the first achievers of a landmark ``p`` are
its achievers that are relaxed-reachable without ever making ``p`` true; the preconditions all of
them share are landmarks too, ordered greedy-necessarily before ``p``. Where the first achievers
share no precondition but each needs an atom of one predicate (some truck at the depot), the
disjunction of those atoms (at most four) is a landmark as well, as in Fast Downward's lm_rhw.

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


MAX_DISJUNCTION = 4   # as Fast Downward's RHW landmarks


def _predicate(name: str) -> str:
    """'(on a b)' -> 'on'; the complement '(not (on a b))' -> 'not on'."""
    if name.startswith("(not ("):
        return "not " + name[6:].split(" ", 1)[0].rstrip(")")
    return name[1:].split(" ", 1)[0].rstrip(")")


class LandmarkGraph:
    """Landmarks with greedy-necessary orders.

    An atomic landmark is identified by its atom id; a disjunctive one (one of up to
    `MAX_DISJUNCTION` atoms of the same predicate, e.g. "some truck is at l") by a virtual id
    ``n_atoms + j`` with its atoms in ``disjunctive[j]``.
    """

    def __init__(self, task: Task) -> None:
        relaxed = RelaxedTask(task)
        n = len(task.atoms)
        init_atoms = bits(task.init)
        init_set = set(init_atoms)
        predicate = [_predicate(a) for a in task.atoms]
        self.n_atoms = n
        self.disjunctive: list[frozenset[int]] = []
        disj_id: dict[frozenset[int], int] = {}
        in_disjunction: set[int] = set()
        self.landmarks: list[int] = []
        self.parents: dict[int, set[int]] = {}   # landmark -> landmarks greedy-necessary before it
        queue = list(task.goal)
        found = set(queue)

        def atoms_of(lm: int):
            return (lm,) if lm < n else tuple(self.disjunctive[lm - n])

        while queue:
            p = queue.pop()
            self.landmarks.append(p)
            self.parents.setdefault(p, set())
            atoms = atoms_of(p)
            if any(a in init_set for a in atoms):
                continue
            achievers = sorted({o for a in atoms for o in relaxed.achievers[a]})
            reach = relaxed.reachable(init_atoms, excluded_ops=frozenset(achievers))
            first = [o for o in achievers if all(reach[q] for q in relaxed.pre[o])]
            if not first:
                continue
            pres = [set(relaxed.pre[o]) for o in first]
            shared = set.intersection(*pres)
            for q in sorted(shared):
                if q in atoms:
                    continue
                self.parents[p].add(q)
                if q not in found:
                    found.add(q)
                    queue.append(q)
            # one atom of each first achiever's precondition, all of one predicate: a disjunction
            groups: dict[str, set[int]] = {}
            for k, pre in enumerate(pres):
                by_pred: dict[str, set[int]] = {}
                for q in pre - shared:
                    by_pred.setdefault(predicate[q], set()).add(q)
                if k == 0:
                    groups = by_pred
                else:
                    groups = {name: qs | by_pred[name] for name, qs in groups.items() if name in by_pred}
                if not groups:
                    break
            for name in sorted(groups):
                d = frozenset(groups[name])
                if not 2 <= len(d) <= MAX_DISJUNCTION or d & init_set or d & found:
                    continue   # too weak, already true, or implied by an atomic landmark
                if d not in disj_id:
                    if d & in_disjunction:
                        continue   # overlaps another disjunction
                    disj_id[d] = n + len(self.disjunctive)
                    self.disjunctive.append(d)
                    in_disjunction |= d
                q = disj_id[d]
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
        n = len(task.atoms) + len(self.graph.disjunctive)
        # a disjunctive landmark j is bit n_atoms + j of an "extended" state: set when one of
        # its atoms is true
        self.disj = [(1 << (self.graph.n_atoms + j), sum(1 << a for a in d))
                     for j, d in enumerate(self.graph.disjunctive)]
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
        self.lm_adds = [self._extend(op.add_mask) & self.lm_mask for op in task.operators]

    def _extend(self, state: int) -> int:
        """The state with the bits of its true disjunctive landmarks set."""
        for bit, atoms in self.disj:
            if state & atoms:
                state |= bit
        return state

    def _progress(self, reached_before: int, state: int) -> int:
        new = self._extend(state) & self.lm_mask & ~reached_before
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
            r = self._extend(child) & self.lm_mask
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
        false_reached = r & ~self._extend(state)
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

"""The planner's hot loops compiled with numba: successor generation, the relaxed exploration
(h^max / h^add), the FF relaxed plan and LM-cut.

Each kernel replicates its Python original step for step (`Task.applicable`,
`relaxation.RelaxedTask.explore` with the same queue discipline: FIFO buckets for unit costs, a
(cost, atom) heap otherwise; `FFHeuristic`'s extraction order; `lmcut.LMCut`), so code may switch
from Python to a kernel in the middle of a search without changing what the search does
(`planner.warmup`; `tests/planner/test_compiled.py` checks the agreement). Importing numba and
loading the cached machine code costs about half a second, which is why small tasks never import
this module. `./tampil setup` fills numba's on-disk cache (`python -m planner.kernels`).

Costs are int64 with `INF` for unreached atoms; the arrays are built once per task.
"""
from __future__ import annotations

import numpy as np
from numba import njit

INF = np.int64(1 << 62)


@njit(cache=True, nogil=True)
def _explore_unit(atoms, additive, goal_flags, n_goals, n_pre, pre_of_start, pre_of,
                  add_start, add, no_pre, cost, supp, head, tail):
    """FIFO buckets by cost (unit-cost operators): `RelaxedTask._explore_unit`.

    ``head``/``tail``: one slot per possible cost; False when a cost outgrew them (the caller
    retries with larger ones).
    """
    m = n_pre.shape[0]
    cost[:] = INF
    supp[:] = -1
    head[:] = -1
    tail[:] = -1
    n_slots = head.shape[0]
    acc = np.zeros(m, np.int64)
    remaining = n_pre.copy()
    cap_e = atoms.shape[0] + add.shape[0] + 1
    ent_atom = np.empty(cap_e, np.int64)
    ent_next = np.empty(cap_e, np.int64)
    ne = 0
    n_buckets = 1
    for a in atoms:
        cost[a] = 0
        ent_atom[ne] = a
        ent_next[ne] = -1
        if tail[0] < 0:
            head[0] = ne
        else:
            ent_next[tail[0]] = ne
        tail[0] = ne
        ne += 1
    for o in no_pre:
        for j in range(add_start[o], add_start[o + 1]):
            b = add[j]
            if cost[b] > 1:
                cost[b] = 1
                supp[b] = o
                ent_atom[ne] = b
                ent_next[ne] = -1
                if tail[1] < 0:
                    head[1] = ne
                else:
                    ent_next[tail[1]] = ne
                tail[1] = ne
                ne += 1
                n_buckets = 2
    goals_left = n_goals
    c = 0
    while c < n_buckets:
        e = head[c]
        while e >= 0:
            a = ent_atom[e]
            e = ent_next[e]
            if cost[a] != c:
                continue
            if goal_flags[a]:
                goals_left -= 1
                if goals_left == 0:
                    return True
            for k in range(pre_of_start[a], pre_of_start[a + 1]):
                o = pre_of[k]
                if additive:
                    acc[o] += c
                elif c > acc[o]:
                    acc[o] = c
                remaining[o] -= 1
                if remaining[o] == 0:
                    nc = acc[o] + 1
                    for j in range(add_start[o], add_start[o + 1]):
                        b = add[j]
                        if nc < cost[b]:
                            if nc >= n_slots:
                                return False
                            cost[b] = nc
                            supp[b] = o
                            ent_atom[ne] = b
                            ent_next[ne] = -1
                            if tail[nc] < 0:
                                head[nc] = ne
                            else:
                                ent_next[tail[nc]] = ne
                            tail[nc] = ne
                            ne += 1
                            if nc + 1 > n_buckets:
                                n_buckets = nc + 1
        c += 1
    return True


@njit(cache=True, nogil=True)
def _explore_heap(atoms, additive, goal_flags, n_goals, op_cost, n_pre, pre_of_start, pre_of,
                  add_start, add, no_pre, cost, supp):
    """Dijkstra over (cost, atom) keys (any non-negative costs): `RelaxedTask.explore`."""
    m = n_pre.shape[0]
    cost[:] = INF
    supp[:] = -1
    acc = np.zeros(m, np.int64)
    remaining = n_pre.copy()
    cap = atoms.shape[0] + add.shape[0] + 1
    hc = np.empty(cap, np.int64)
    ha = np.empty(cap, np.int64)
    size = 0
    for a in atoms:
        cost[a] = 0
        size = _heap_push(hc, ha, size, 0, a)
    for o in no_pre:
        c = op_cost[o]
        for j in range(add_start[o], add_start[o + 1]):
            b = add[j]
            if c < cost[b]:
                cost[b] = c
                supp[b] = o
                size = _heap_push(hc, ha, size, c, b)
    goals_left = n_goals
    while size > 0:
        c = hc[0]
        a = ha[0]
        size = _heap_pop(hc, ha, size)
        if c > cost[a]:
            continue
        if goal_flags[a]:
            goals_left -= 1
            if goals_left == 0:
                return True
        for k in range(pre_of_start[a], pre_of_start[a + 1]):
            o = pre_of[k]
            if additive:
                acc[o] += c
            elif c > acc[o]:
                acc[o] = c
            remaining[o] -= 1
            if remaining[o] == 0:
                nc = acc[o] + op_cost[o]
                for j in range(add_start[o], add_start[o + 1]):
                    b = add[j]
                    if nc < cost[b]:
                        cost[b] = nc
                        supp[b] = o
                        size = _heap_push(hc, ha, size, nc, b)
    return True


@njit(cache=True, nogil=True, inline="always")
def _heap_push(hc, ha, size, c, a):
    """Push (c, a) on the binary heap of (cost, atom) pairs held in ``hc``/``ha``; new size."""
    j = size
    while j > 0:
        p = (j - 1) >> 1
        pc = hc[p]
        if c < pc or (c == pc and a < ha[p]):
            hc[j] = pc
            ha[j] = ha[p]
            j = p
        else:
            break
    hc[j] = c
    ha[j] = a
    return size + 1


@njit(cache=True, nogil=True, inline="always")
def _heap_pop(hc, ha, size):
    """Drop the smallest pair (read it from ``hc[0]``, ``ha[0]`` first); new size."""
    size -= 1
    c = hc[size]
    a = ha[size]
    j = 0
    while True:
        child = 2 * j + 1
        if child >= size:
            break
        right = child + 1
        if right < size and (hc[right] < hc[child] or (hc[right] == hc[child] and ha[right] < ha[child])):
            child = right
        if hc[child] < c or (hc[child] == c and ha[child] < a):
            hc[j] = hc[child]
            ha[j] = ha[child]
            j = child
        else:
            break
    hc[j] = c
    ha[j] = a
    return size


@njit(cache=True, nogil=True)
def _explore(atoms, additive, unit, goal_flags, n_goals, op_cost, n_pre, pre_of_start, pre_of,
             add_start, add, no_pre, cost, supp, head, tail):
    """False when the unit-cost buckets ``head``/``tail`` were too few (retry with more)."""
    if unit:
        return _explore_unit(atoms, additive, goal_flags, n_goals, n_pre, pre_of_start, pre_of,
                             add_start, add, no_pre, cost, supp, head, tail)
    return _explore_heap(atoms, additive, goal_flags, n_goals, op_cost, n_pre, pre_of_start,
                         pre_of, add_start, add, no_pre, cost, supp)


@njit(cache=True, nogil=True)
def _goal_value(goal, cost, additive):
    h = 0
    for g in goal:
        c = cost[g]
        if c >= INF:
            return -1
        if additive:
            h += c
        elif c > h:
            h = c
    return h


@njit(cache=True, nogil=True)
def _value(atoms, additive, unit, goal, goal_flags, n_goals, op_cost, n_pre, pre_of_start, pre_of,
           add_start, add, no_pre, cost, supp, head, tail):
    """h^add (additive) or h^max of the state with these true atoms; -1 dead end, -2 retry."""
    if not _explore(atoms, additive, unit, goal_flags, n_goals, op_cost, n_pre, pre_of_start,
                    pre_of, add_start, add, no_pre, cost, supp, head, tail):
        return -2
    return _goal_value(goal, cost, additive)


@njit(cache=True, nogil=True)
def _ff(atoms, applicable, unit, goal, goal_flags, n_goals, op_cost, n_pre, pre_of_start, pre_of,
        add_start, add, no_pre, pre_start, pre, cost, supp, head, tail):
    """(h^FF, -1 for a dead end or -2 to retry; preferred operators): `FFHeuristic.evaluate`."""
    empty = np.empty(0, np.int64)
    if not _explore(atoms, True, unit, goal_flags, n_goals, op_cost, n_pre, pre_of_start, pre_of,
                    add_start, add, no_pre, cost, supp, head, tail):
        return -2, empty
    for g in goal:
        if cost[g] >= INF:
            return -1, empty
    n = cost.shape[0]
    marked = np.zeros(n, np.bool_)
    in_plan = np.zeros(n_pre.shape[0], np.bool_)
    stack = np.empty(goal.shape[0] + pre.shape[0] + 1, np.int64)
    top = 0
    for g in goal:
        stack[top] = g
        top += 1
    h = 0
    n_plan = 0
    while top > 0:
        top -= 1
        a = stack[top]
        if marked[a]:
            continue
        marked[a] = True
        if cost[a] == 0 and supp[a] < 0:
            continue
        o = supp[a]
        if in_plan[o]:
            continue
        in_plan[o] = True
        n_plan += 1
        h += op_cost[o]
        for k in range(pre_start[o], pre_start[o + 1]):
            p = pre[k]
            if not marked[p]:
                stack[top] = p
                top += 1
    if n_plan == 0:
        return h, empty
    out = np.empty(applicable.shape[0], np.int64)
    k = 0
    for o in applicable:
        if in_plan[o]:
            out[k] = o
            k += 1
    return h, out[:k]


def _csr(lists) -> tuple[np.ndarray, np.ndarray]:
    starts = np.zeros(len(lists) + 1, np.int64)
    starts[1:] = np.cumsum([len(x) for x in lists])
    flat = np.fromiter((v for x in lists for v in x), np.int64, count=int(starts[-1]))
    return starts, flat


class Kernels:
    """The compiled counterpart of a `RelaxedTask`: flat int64 arrays and three entry points."""

    def __init__(self, relaxed) -> None:
        self.unit = bool(relaxed.unit_cost)
        goal = list(dict.fromkeys(relaxed.goal))
        self.goal = np.array(goal, np.int64)
        self.goal_flags = np.zeros(relaxed.n_atoms, np.bool_)
        self.goal_flags[self.goal] = True
        self.n_goals = len(goal)
        self.op_cost = np.array(relaxed.cost, np.int64)
        self.n_pre = np.array(relaxed.n_pre, np.int64)
        self.pre_of_start, self.pre_of = _csr(relaxed.pre_of)
        self.add_start, self.add = _csr(relaxed.add)
        self.pre_start, self.pre = _csr(relaxed.pre)
        self.no_pre = np.array(relaxed.no_pre, np.int64)
        self.cost = np.empty(relaxed.n_atoms, np.int64)
        self.supp = np.empty(relaxed.n_atoms, np.int64)
        self._buckets(64)

    def _buckets(self, n: int) -> None:
        self.head = np.empty(n, np.int64)
        self.tail = np.empty(n, np.int64)

    def _args(self):
        return (self.goal_flags, self.n_goals, self.op_cost, self.n_pre, self.pre_of_start,
                self.pre_of, self.add_start, self.add, self.no_pre)

    def explore(self, atoms, additive: bool) -> tuple[np.ndarray, np.ndarray]:
        """(cost, supporter) per atom, as `RelaxedTask.explore` (unreached atoms: `INF`, -1)."""
        atoms = np.asarray(atoms, np.int64)
        while not _explore(atoms, additive, self.unit, *self._args(), self.cost, self.supp,
                           self.head, self.tail):
            self._buckets(2 * len(self.head))
        return self.cost, self.supp

    def value(self, atoms, additive: bool) -> int | None:
        """h^add or h^max; None for a dead end."""
        atoms = np.asarray(atoms, np.int64)
        while True:
            h = _value(atoms, additive, self.unit, self.goal, *self._args(), self.cost, self.supp,
                       self.head, self.tail)
            if h != -2:
                return None if h < 0 else int(h)
            self._buckets(2 * len(self.head))

    def ff(self, atoms, applicable) -> tuple[int | None, list[int]]:
        """h^FF and the preferred operators among ``applicable`` (None: no preferred wanted)."""
        atoms = np.asarray(atoms, np.int64)
        app = np.asarray(applicable if applicable is not None else (), np.int64)
        while True:
            h, pref = _ff(atoms, app, self.unit, self.goal, *self._args(), self.pre_start,
                          self.pre, self.cost, self.supp, self.head, self.tail)
            if h != -2:
                break
            self._buckets(2 * len(self.head))
        if h < 0:
            return None, []
        return int(h), pref.tolist()



@njit(cache=True, nogil=True)
def _lmcut(atoms, start, goal_atom, n_pre, pre_of_start, pre_of, add_start, add, ach_start, ach,
           base_cost):
    """LM-cut of the state with these true atoms (-1: dead end): `lmcut.LMCut.evaluate`."""
    n = ach_start.shape[0] - 1
    m = base_cost.shape[0]
    opc = base_cost.copy()
    cost = np.empty(n, np.int64)
    acc = np.empty(m, np.int64)
    pcf = np.empty(m, np.int64)
    remaining = np.empty(m, np.int64)
    cap = atoms.shape[0] + add.shape[0] + 2
    hc = np.empty(cap, np.int64)
    ha = np.empty(cap, np.int64)
    zone = np.empty(n, np.bool_)
    seen = np.empty(n, np.bool_)
    stack = np.empty(n + 1, np.int64)
    in_cut = np.zeros(m, np.bool_)
    cut = np.empty(m, np.int64)
    h = 0
    while True:
        # h^max under the current costs, with each operator's last-settled precondition
        cost[:] = INF
        acc[:] = 0
        pcf[:] = -1
        remaining[:] = n_pre
        size = 0
        for a in atoms:
            cost[a] = 0
            size = _heap_push(hc, ha, size, 0, a)
        cost[start] = 0
        size = _heap_push(hc, ha, size, 0, start)
        while size > 0:
            c = hc[0]
            a = ha[0]
            size = _heap_pop(hc, ha, size)
            if c > cost[a]:
                continue
            for k in range(pre_of_start[a], pre_of_start[a + 1]):
                o = pre_of[k]
                remaining[o] -= 1
                if c >= acc[o]:
                    acc[o] = c
                    pcf[o] = a
                if remaining[o] == 0:
                    nc = c + opc[o]
                    for j in range(add_start[o], add_start[o + 1]):
                        b = add[j]
                        if nc < cost[b]:
                            cost[b] = nc
                            size = _heap_push(hc, ha, size, nc, b)
        if cost[goal_atom] >= INF:
            return -1 if h == 0 else h
        if cost[goal_atom] == 0:
            return h
        # goal zone: backwards from the goal along zero-cost operators' precondition choices
        zone[:] = False
        zone[goal_atom] = True
        top = 0
        stack[top] = goal_atom
        top += 1
        while top > 0:
            top -= 1
            a = stack[top]
            for k in range(ach_start[a], ach_start[a + 1]):
                o = ach[k]
                if remaining[o] == 0 and opc[o] == 0:
                    p = pcf[o]
                    if not zone[p]:
                        zone[p] = True
                        stack[top] = p
                        top += 1
        # forward from the state without entering the zone; the cut leads into it
        seen[:] = False
        top = 0
        for a in atoms:
            seen[a] = True
            stack[top] = a
            top += 1
        seen[start] = True
        stack[top] = start
        top += 1
        n_cut = 0
        while top > 0:
            top -= 1
            a = stack[top]
            for k in range(pre_of_start[a], pre_of_start[a + 1]):
                o = pre_of[k]
                if pcf[o] != a or remaining[o] != 0:
                    continue
                for j in range(add_start[o], add_start[o + 1]):
                    b = add[j]
                    if zone[b]:
                        if not in_cut[o]:
                            in_cut[o] = True
                            cut[n_cut] = o
                            n_cut += 1
                    elif not seen[b]:
                        seen[b] = True
                        stack[top] = b
                        top += 1
        least = INF
        for i in range(n_cut):
            if opc[cut[i]] < least:
                least = opc[cut[i]]
        h += least
        for i in range(n_cut):
            opc[cut[i]] -= least
            in_cut[cut[i]] = False


class LMCutKernels:
    """The compiled counterpart of `lmcut.LMCut`'s evaluation (same artificial START/GOAL)."""

    def __init__(self, lmcut) -> None:
        self.start, self.goal_atom = lmcut.START, lmcut.GOAL
        self.n_pre = np.array([len(p) for p in lmcut.pre], np.int64)
        self.pre_of_start, self.pre_of = _csr(lmcut.pre_of)
        self.add_start, self.add = _csr(lmcut.add)
        self.ach_start, self.ach = _csr(lmcut.achievers)
        self.base_cost = np.array(lmcut.base_cost, np.int64)

    def value(self, atoms) -> int | None:
        h = _lmcut(np.asarray(atoms, np.int64), self.start, self.goal_atom, self.n_pre,
                   self.pre_of_start, self.pre_of, self.add_start, self.add, self.ach_start,
                   self.ach, self.base_cost)
        return None if h < 0 else int(h)


@njit(cache=True, nogil=True)
def _applicable(atoms, always, key_start, key_ops, pre_start, pre, truth, out):
    """`Task.applicable`: operators filed under a true atom whose preconditions all hold."""
    for a in atoms:
        truth[a] = True
    k = 0
    for o in always:
        out[k] = o
        k += 1
    for a in atoms:
        for i in range(key_start[a], key_start[a + 1]):
            o = key_ops[i]
            ok = True
            for j in range(pre_start[o], pre_start[o + 1]):
                if not truth[pre[j]]:
                    ok = False
                    break
            if ok:
                out[k] = o
                k += 1
    for a in atoms:
        truth[a] = False
    return k


class SuccessorKernel:
    """The compiled counterpart of `Task.applicable` (same index, same order)."""

    def __init__(self, task) -> None:
        self.always = np.array(task._always, np.int64)
        self.key_start, self.key_ops = _csr(task._by_key)
        self.pre_start, self.pre = _csr([op.pre for op in task.operators])
        self.truth = np.zeros(len(task.atoms), np.bool_)
        self.out = np.empty(len(task.operators), np.int64)

    def applicable(self, atoms) -> list[int]:
        k = _applicable(np.asarray(atoms, np.int64), self.always, self.key_start, self.key_ops,
                        self.pre_start, self.pre, self.truth, self.out)
        return self.out[:k].tolist()

def warm() -> None:
    """Compile every kernel into numba's on-disk cache (`./tampil setup` runs this once)."""
    from .instantiate import instantiate
    from .heuristics.lmcut import LMCut
    from .heuristics.relaxation import RelaxedTask
    from .pddl import parse_domain_text, parse_problem_text
    from .task import bits
    d = parse_domain_text("(define (domain warm) (:predicates (p) (q))"
                          " (:action a :parameters () :precondition (p) :effect (q)))")
    task = instantiate(d, parse_problem_text("(define (problem w) (:domain warm) (:init (p)) (:goal (q)))", d))
    k = Kernels(RelaxedTask(task))
    atoms = bits(task.init)
    for additive in (True, False):
        k.explore(atoms, additive)
        k.value(atoms, additive)
    k.ff(atoms, task.applicable(task.init))
    LMCutKernels(LMCut(task)).value(atoms)


if __name__ == "__main__":
    warm()

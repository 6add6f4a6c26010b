"""h^add / h^max over numpy arrays: the large-task counterpart of `relaxation.RelaxedTask.explore`."""
from __future__ import annotations

import numpy as np
from scipy.sparse import csr_matrix

from .relaxation import RelaxedTask


class VectorRelaxation:
    """h^add / h^max by Bellman-Ford sweeps in numpy, for large tasks.

    Each sweep computes every operator's cost from its preconditions' costs (a segmented sum or
    max), then every atom's cost as the cheapest achiever's; sweeps repeat until nothing
    changes (as many as the longest chain of best supporters, about 10-20 on IPC tasks).
    """

    def __init__(self, relaxed: RelaxedTask) -> None:
        m = len(relaxed.pre)
        self.n_atoms = relaxed.n_atoms
        with_pre = [o for o in range(m) if relaxed.pre[o]]
        self.pre_ops = np.array(with_pre, dtype=np.int64)
        self.pre_flat = np.array([p for o in with_pre for p in relaxed.pre[o]], dtype=np.int64)
        lens = np.array([len(relaxed.pre[o]) for o in with_pre], dtype=np.int64)
        self.pre_starts = np.concatenate(([0], np.cumsum(lens)[:-1])).astype(np.int64)
        self.op_cost = np.array(relaxed.cost, dtype=np.float64)
        self.pre_op_cost = self.op_cost[self.pre_ops]
        pairs = sorted((a, o) for o in range(m) for a in relaxed.add[o])
        atoms = np.array([a for a, _ in pairs], dtype=np.int64)
        self.ach_ops = np.array([o for _, o in pairs], dtype=np.int64)
        first = np.ones(len(atoms), dtype=bool)
        first[1:] = atoms[1:] != atoms[:-1]
        self.ach_starts = np.flatnonzero(first)
        self.ach_atoms = atoms[self.ach_starts]
        self.arange_pairs = np.arange(len(pairs))
        rows = np.repeat(self.pre_ops, lens)
        self.pre_matrix = csr_matrix((np.ones(len(rows)), (rows, self.pre_flat)), shape=(m, self.n_atoms))

    def explore(self, atoms, additive: bool):
        cost = np.full(self.n_atoms, np.inf)
        cost[list(atoms)] = 0.0
        opc = self.op_cost.copy()
        if len(self.ach_atoms) == 0:
            return cost, opc
        ach_atoms, ach_ops, starts = self.ach_atoms, self.ach_ops, self.ach_starts
        while True:
            if additive:
                opc = self.pre_matrix @ cost   # sum over preconditions
                opc += self.op_cost
            elif len(self.pre_ops):
                opc[self.pre_ops] = np.maximum.reduceat(cost.take(self.pre_flat), self.pre_starts) + self.pre_op_cost
            cur = cost.take(ach_atoms)
            new = np.minimum.reduceat(opc.take(ach_ops), starts)
            np.minimum(new, cur, out=new)
            if np.array_equal(new, cur):
                return cost, opc
            cost.put(ach_atoms, new)

    def supporters(self, cost, opc) -> list[int]:
        """For each atom the first cheapest achiever (-1 for atoms without one)."""
        vals = opc[self.ach_ops]
        best = np.minimum.reduceat(vals, self.ach_starts)
        is_best = vals == np.repeat(best, np.diff(np.append(self.ach_starts, len(vals))))
        idx = np.where(is_best, self.arange_pairs, len(vals))
        first = np.minimum.reduceat(idx, self.ach_starts)
        supp = np.full(self.n_atoms, -1, dtype=np.int64)
        ok = first < len(vals)
        supp[self.ach_atoms[ok]] = self.ach_ops[first[ok]]
        supp[cost == 0] = -1   # true atoms need no supporter
        return supp.tolist()

"""The ground STRIPS task that search and heuristics work on.

Atoms are integer ids; a state is a Python int used as a bitset (bit i set = atom i true), so
states hash, compare and copy in C. Negative conditions are compiled away: for an atom ``p`` used
negatively, a complement atom ``(not p)`` is maintained by every operator touching ``p``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from time import perf_counter

from .symbols import Action
from .warmup import WarmUp


@dataclass(eq=False)
class Operator:
    """A ground action: precondition, add and delete lists as atom ids."""

    schema: str
    args: tuple[str, ...]
    pre: tuple[int, ...]
    add: tuple[int, ...]
    delete: tuple[int, ...]
    cost: int = 1
    pre_mask: int = 0
    add_mask: int = 0
    keep_mask: int = -1          # ~delete mask: state & keep_mask removes the deletes

    def __post_init__(self) -> None:
        self.pre_mask = _mask(self.pre)
        self.add_mask = _mask(self.add)
        self.keep_mask = ~_mask(self.delete)

    @property
    def name(self) -> str:
        return "(" + " ".join((self.schema,) + self.args) + ")"

    def action(self) -> Action:
        return Action(self.schema, *self.args)

    def apply(self, state: int) -> int:
        return (state & self.keep_mask) | self.add_mask


def _mask(ids) -> int:
    m = 0
    for i in ids:
        m |= 1 << i
    return m


def bits(state: int) -> list[int]:
    """The ids of the atoms true in a state."""
    out = []
    while state:
        low = state & -state
        out.append(low.bit_length() - 1)
        state ^= low
    return out


@dataclass(eq=False)
class Task(WarmUp):
    atoms: list[str]                 # id -> printable name, e.g. "(on a b)" or "(not (open j))"
    init: int
    goal: tuple[int, ...]
    operators: list[Operator]
    unit_cost: bool = field(default=True, init=False)   # every operator costs 1
    _by_key: list[list[int]] = field(default_factory=list, repr=False)
    _always: list[int] = field(default_factory=list, repr=False)

    def __post_init__(self) -> None:
        self.goal_mask = _mask(self.goal)
        self.unit_cost = all(op.cost == 1 for op in self.operators)
        self._build_successor_index()
        self._init_warmup(None)   # the successor generator moves to numba once it pays

    def _build_successor_index(self) -> None:
        # Each operator is filed under one of its preconditions, the one needed by the fewest
        # operators: a state then only looks at operators filed under its true atoms.
        uses = [0] * len(self.atoms)
        for op in self.operators:
            for p in op.pre:
                uses[p] += 1
        self._by_key = [[] for _ in self.atoms]
        self._always = []
        for i, op in enumerate(self.operators):
            if op.pre:
                key = min(op.pre, key=lambda p: (uses[p], p))
                self._by_key[key].append(i)
            else:
                self._always.append(i)

    def applicable(self, state: int, true_atoms: list[int] | None = None) -> list[int]:
        """Ids of the operators applicable in ``state`` (``true_atoms``: its bits, if known)."""
        atoms = true_atoms if true_atoms is not None else bits(state)
        if self.kernels is not None:
            return self.kernels.applicable(atoms)
        t0 = perf_counter()
        ops = self.operators
        out = list(self._always)
        for a in atoms:
            for i in self._by_key[a]:
                m = ops[i].pre_mask
                if state & m == m:
                    out.append(i)
        self._timed(t0)
        return out

    def _kernels(self):
        from .kernels import SuccessorKernel
        return SuccessorKernel(self)

    def with_unit_costs(self) -> "Task":
        """The same task with every operator costing 1 (operator ids unchanged)."""
        ops = [Operator(op.schema, op.args, op.pre, op.add, op.delete, 1) for op in self.operators]
        return Task(self.atoms, self.init, self.goal, ops)

    def is_goal(self, state: int) -> bool:
        return state & self.goal_mask == self.goal_mask

    def describe(self, state: int) -> list[str]:
        return [self.atoms[i] for i in bits(state)]

"""Candidate atoms as index tensors: what the decoders read, and the converse pairs.

An observation's candidate atoms (`sim.predicates.all_ground_atoms` over its objects) become
rows (predicate id, first argument slot, second argument slot), -1 for a missing argument
(arity 0 and 1: zero-filled embeddings, as the thesis). `CONVERSE` maps right -> left and
behind -> front with the arguments swapped: a model that predicts only left and front and reads
right(a, b) as left(b, a) is consistent by construction.
"""
from __future__ import annotations

from functools import lru_cache
from typing import Sequence

import torch

from planner import Atom

CONVERSE = {"right": "left", "behind": "front"}


@lru_cache(maxsize=1)
def predicates() -> tuple[str, ...]:
    from planner.vocabulary import vocabulary
    return vocabulary()[0]


def predicate_index(name: str) -> int:
    return predicates().index(name)


def atom_rows(atoms: Sequence[Atom], objects: Sequence[str], converse: bool = False) -> torch.Tensor:
    """(A, 3) int64 rows (predicate, slot of arg 1, slot of arg 2) of `atoms` over `objects`; with
    `converse`, right/behind rows become the transposed left/front rows."""
    slot = {n: i for i, n in enumerate(objects)}
    rows = []
    for a in atoms:
        name, args = a.name, list(a.args)
        if converse and name in CONVERSE:
            name, args = CONVERSE[name], args[::-1]
        try:
            ids = [slot[x] for x in args] + [-1] * (2 - len(args))
        except KeyError as err:
            raise ValueError(f"atom {a} names {err.args[0]!r}, not among the objects {list(objects)}") from None
        rows.append([predicate_index(name), *ids])
    return torch.tensor(rows, dtype=torch.int64).reshape(-1, 3)

"""The tabletop domain's vocabulary, read once from its PDDL file (the one place it is written):
predicate names and arities, action names, concrete object types. Learned models number predicates
and actions in this sorted order."""
from __future__ import annotations

from functools import lru_cache


@lru_cache(maxsize=1)
def vocabulary() -> tuple[tuple[str, ...], dict[str, int], tuple[str, ...]]:
    """(predicate names, predicate -> arity, action names) of the tabletop domain, sorted."""
    from planner.pddl import load_domain
    d = load_domain("tabletop")
    arity = {p: len(a) for p, a in d.predicates.items()}
    return tuple(sorted(arity)), arity, tuple(sorted(s.name for s in d.schemas))


@lru_cache(maxsize=1)
def concrete_types() -> frozenset[str]:
    """The tabletop domain's types that no other type derives from (those objects are declared with)."""
    from planner.pddl import load_domain
    d = load_domain("tabletop")
    parents = set(d.types.values())
    return frozenset(t for t in d.types if t not in parents)


def predicate_id(name: str) -> int:
    return vocabulary()[0].index(name)


def action_id(name: str) -> int:
    return vocabulary()[2].index(name)

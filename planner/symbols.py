"""The symbolic vocabulary every package shares: ground atoms, literals and actions.

These are plain, hashable, immutable values. ``str()`` gives the PDDL / IPC form
(``(on a b)``, ``(pick block1)``) and ``parse`` reads it back.
"""
from __future__ import annotations

from typing import Iterable, Union


def _split_sexpr(text: str, what: str) -> tuple[str, tuple[str, ...]]:
    body = text.strip()
    if not (body.startswith("(") and body.endswith(")")):
        raise ValueError(f"{what} must look like '(name arg ...)', got {text!r}")
    parts = body[1:-1].split()
    if not parts or any("(" in p or ")" in p for p in parts):
        raise ValueError(f"{what} must look like '(name arg ...)', got {text!r}")
    return parts[0].lower(), tuple(p.lower() for p in parts[1:])


class _Ground:
    """A name applied to object names; the shared shape of atoms and actions."""

    __slots__ = ("name", "args", "_hash")
    name: str
    args: tuple[str, ...]

    def __init__(self, name: str, *args: str) -> None:
        if len(args) == 1 and not isinstance(args[0], str):
            args = tuple(args[0])  # Atom("on", ("a", "b")) as well as Atom("on", "a", "b")
        object.__setattr__(self, "name", name)
        object.__setattr__(self, "args", tuple(args))
        object.__setattr__(self, "_hash", hash((type(self).__name__, name, self.args)))

    def __setattr__(self, key, value):  # immutable
        raise AttributeError(f"{type(self).__name__} is immutable")

    def __eq__(self, other: object) -> bool:
        return type(other) is type(self) and other.name == self.name and other.args == self.args

    def __lt__(self, other: "_Ground") -> bool:
        return (self.name, self.args) < (other.name, other.args)

    def __hash__(self) -> int:
        return self._hash

    def __str__(self) -> str:
        return "(" + " ".join((self.name,) + self.args) + ")"

    def __repr__(self) -> str:
        return f"{type(self).__name__}{str(self)}"

    def __reduce__(self):
        return (type(self), (self.name, *self.args))

    @classmethod
    def parse(cls, text: str):
        """Read the PDDL form, e.g. ``Atom.parse("(on a b)")``."""
        name, args = _split_sexpr(text, cls.__name__)
        return cls(name, *args)


class Atom(_Ground):
    """A ground atom: a predicate applied to objects, e.g. ``Atom("on", "a", "b")``."""

    __slots__ = ()

    @property
    def predicate(self) -> str:
        return self.name

    def __invert__(self) -> "Literal":
        return Literal(self, negated=True)


class Action(_Ground):
    """A ground action: an operator name applied to objects, e.g. ``Action("pick", "block1")``."""

    __slots__ = ()


class Literal:
    """An atom or its negation, as goals and preconditions use them (``~atom`` negates)."""

    __slots__ = ("atom", "negated")

    def __init__(self, atom: Atom, negated: bool = False) -> None:
        object.__setattr__(self, "atom", atom)
        object.__setattr__(self, "negated", bool(negated))

    def __setattr__(self, key, value):
        raise AttributeError("Literal is immutable")

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Literal) and (self.atom, self.negated) == (other.atom, other.negated)

    def __hash__(self) -> int:
        return hash((self.atom, self.negated))

    def __invert__(self) -> "Literal":
        return Literal(self.atom, not self.negated)

    def __str__(self) -> str:
        return f"(not {self.atom})" if self.negated else str(self.atom)

    def __repr__(self) -> str:
        return f"Literal{str(self)}"

    def holds(self, true_atoms: "set[Atom] | frozenset[Atom]") -> bool:
        return (self.atom in true_atoms) != self.negated


LiteralLike = Union[Atom, Literal]


def as_literals(items: Iterable[LiteralLike]) -> tuple[Literal, ...]:
    """Accept atoms (positive) and literals alike."""
    out = []
    for item in items:
        if isinstance(item, Atom):
            out.append(Literal(item))
        elif isinstance(item, Literal):
            out.append(item)
        else:
            raise TypeError(f"expected an Atom or Literal, got {item!r}")
    return tuple(out)

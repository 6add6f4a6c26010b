"""Atoms, actions and literals: the shared symbolic vocabulary."""
import pickle

import pytest

from planner import Action, Atom, Literal


def test_atom_text_round_trip_and_equality():
    a = Atom("on", "a", "b")
    assert str(a) == "(on a b)"
    assert Atom.parse("(ON a  b)") == a == Atom("on", ("a", "b"))
    assert hash(a) == hash(Atom.parse(str(a)))
    assert a != Action("on", "a", "b")  # same shape, different kind
    assert Atom("free").args == () and str(Atom("free")) == "(free)"


def test_atoms_are_immutable_and_picklable():
    a = Atom("clear", "x")
    with pytest.raises(AttributeError):
        a.name = "other"
    assert pickle.loads(pickle.dumps(a)) == a


def test_literal_negation_and_holds():
    a = Atom("open", "jar1")
    lit = ~a
    assert isinstance(lit, Literal) and lit.negated and str(lit) == "(not (open jar1))"
    assert ~lit == Literal(a)
    assert lit.holds(set()) and not lit.holds({a})


@pytest.mark.parametrize("bad", ["on a b", "()", "(on (a) b)", ""])
def test_parse_rejects_malformed_text(bad):
    with pytest.raises(ValueError, match="must look like"):
        Atom.parse(bad)

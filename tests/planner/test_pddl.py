"""Reading PDDL: structure, errors that name file/line/construct, and pddlpy's known bugs fixed."""
from pathlib import Path

import pddlpy
import pytest

from planner import Atom, PDDLError, load_domain, make_problem, parse_domain, parse_problem, solve
from planner.ipc.generate import GENERATORS, domain_path
from planner.ipc.generate import generate
from planner.pddl import check_syntax, parse_domain_text, parse_problem_text, tokens

from planner.pddl import DOMAINS_DIR

TABLETOP = Path(DOMAINS_DIR)
TABLETOP_PROBLEMS = sorted((TABLETOP / "tabletop").glob("*.pddl"))

DOMAIN = """(define (domain d)
  (:requirements :strips :typing :negative-preconditions :equality)
  (:types room ball - object)
  (:constants hall - room)
  (:predicates (at ?b - ball ?r - room) (visited ?r - room) (free))
  (:action move :parameters (?b - ball ?from ?to - room)
    :precondition (and (at ?b ?from) (not (= ?from ?to)) (not (visited ?to)))
    :effect (and (at ?b ?to) (not (at ?b ?from)) (visited ?to))))
"""


def test_tabletop_domain_has_the_thirteen_predicates_and_all_actions():
    d = load_domain("tabletop")
    assert set(d.predicates) == {"open", "free", "ground", "clear", "empty", "holding", "above",
                                 "on", "left", "right", "front", "behind", "in"}
    assert {s.name for s in d.schemas} == {
        "pick", "pick-from", "place", "put-on", "put-in", "grasp", "screw-in", "slide-on",
        "open-drawer", "sweep", "pour", "push", "lift", "turn-on"}
    assert d.is_subtype("tap", "handled") and d.is_subtype("block", "object")
    assert not d.is_subtype("block", "fixture")


def test_structure_of_a_parsed_action():
    d = parse_domain_text(DOMAIN, "d.pddl")
    s = d.schema("move")
    assert s.parameters == (("?b", "ball"), ("?from", "room"), ("?to", "room"))
    assert s.precondition.positive == (("at", "?b", "?from"),)
    assert s.precondition.negative == (("visited", "?to"),)
    assert s.precondition.unequal == (("?from", "?to"),)
    assert s.add == (("at", "?b", "?to"), ("visited", "?to")) and s.delete == (("at", "?b", "?from"),)
    assert d.constants == {"hall": "room"}


def test_negated_goal_stays_negated_where_pddlpy_drops_the_negation(tmp_path):
    dom = tmp_path / "d.pddl"
    dom.write_text(DOMAIN)
    prob = tmp_path / "p.pddl"
    prob.write_text("(define (problem p) (:domain d) (:objects b - ball r1 - room)"
                    " (:init (at b hall)) (:goal (and (at b r1) (not (visited hall)))))")
    # pddlpy's model reports the negated goal as a positive atom (the bug we work around) ...
    goals = {tuple(a.predicate) for a in pddlpy.DomainProblem(str(dom), str(prob)).goals()}
    assert ("visited", "hall") in goals
    # ... ours keeps it negative, and planning respects it
    d = parse_domain(dom)
    p = parse_problem(prob, d)
    assert p.goal.negative == (("visited", "hall"),) and p.goal.positive == (("at", "b", "r1"),)
    r = solve(d, p)
    assert r.solved and [str(a) for a in r.plan] == ["(move b hall r1)"]


def test_equality_is_pruned_and_untyped_parameters_ground(tmp_path):
    # pddlpy grounds an untyped parameter of a typed domain to nothing and keeps (move r r)
    text = DOMAIN.replace("(:action move :parameters (?b - ball ?from ?to - room)",
                          "(:action move :parameters (?b ?from ?to)")
    d = parse_domain_text(text)
    p = parse_problem_text("(define (problem p) (:domain d) (:objects b - ball r1 r2 - room)"
                           " (:init (at b hall)) (:goal (at b r2)))", d)
    from planner.instantiate import instantiate
    task = instantiate(d, p)
    names = {op.name for op in task.operators}
    assert "(move b hall r2)" in names
    assert not any(op.args[1] == op.args[2] for op in task.operators)


@pytest.mark.parametrize("text, where, what", [
    ("(define (domain d) (:predicates (p))\n (:action a :parameters () :precondition (or (p) (p)) :effect (p)))",
     ":2:", "disjunctive"),
    ("(define (domain d) (:predicates (p))\n (:action a :parameters (?x) :precondition () :effect (forall (?y) (p))))",
     ":2:", "forall"),
    ("(define (domain d) (:predicates (p))\n (:action a :parameters () :effect (when (p) (p))))", ":2:", "conditional"),
    ("(define (domain d) (:requirements :strips :typo))", ":1:", "':typo'"),
    ("(define (domain d) (:predicates (p ?x))\n\n (:action a :parameters () :effect (q)))", ":3:", "undeclared predicate 'q'"),
    ("(define (domain d) (:predicates (p ?x))\n (:action a :parameters (?x) :effect (p)))", ":2:", "takes 1 argument"),
    ("(define (domain d) (:predicates (p ?x))\n (:action a :parameters (?x) :effect (p ?y)))", ":2:", "unknown variable ?y"),
    ("(define (domain d) (:types a - b) (:predicates (p ?x - c)))", "", "unknown type 'c'"),
    ("(define (domain d) (:predicates (p))", ":1:", "never closed"),
    ("(define (domain d) (:predicates (p)))\n)", ":2:", "unbalanced ')'"),
    ("(define (domain d) (:durative-action a))", ":1:", "durative-action"),
])
def test_bad_domains_are_rejected_with_file_line_and_construct(text, where, what):
    with pytest.raises(PDDLError) as e:
        parse_domain_text(text, "bad.pddl")
    assert str(e.value).startswith("bad.pddl" + where.rstrip(":")) if where else "bad.pddl" in str(e.value)
    assert what in str(e.value)


@pytest.mark.parametrize("problem, what", [
    ("(define (problem p) (:domain other) (:objects b - ball) (:init) (:goal (free)))", "domain 'other'"),
    ("(define (problem p) (:domain d) (:objects b - ball) (:init (at b nowhere)) (:goal (free)))", "unknown object 'nowhere'"),
    ("(define (problem p) (:domain d) (:objects b - ball) (:init (at hall b)) (:goal (free)))", "'hall' is a room, not a ball"),
    ("(define (problem p) (:domain d) (:objects b - sphere) (:init) (:goal (free)))", "unknown type 'sphere'"),
    ("(define (problem p) (:domain d) (:objects b - ball) (:init))", "no (:goal"),
    ("(define (problem p) (:domain d) (:objects b - ball) (:init) (:goal (or (free) (free))))", "disjunctive"),
])
def test_bad_problems_are_rejected(problem, what):
    d = parse_domain_text(DOMAIN, "d.pddl")
    with pytest.raises(PDDLError, match="p.pddl") as e:
        parse_problem_text(problem, d, "p.pddl")
    assert what in str(e.value)


def test_requirement_flags_beyond_strips_are_accepted_when_unused():
    d = parse_domain_text("(define (domain d) (:requirements :adl :typing) (:predicates (p))"
                          " (:action a :parameters () :precondition (and) :effect (p)))")
    assert ":adl" in d.requirements


def test_missing_file_gives_a_clear_error(tmp_path):
    with pytest.raises(PDDLError, match="cannot read"):
        parse_domain(tmp_path / "nope.pddl")
    with pytest.raises(PDDLError, match="no such domain file or bundled domain"):
        load_domain("nope")


def test_strict_mode_runs_pddlpys_grammar():
    with pytest.raises(PDDLError, match="syntax error"):
        check_syntax("(define (domain d) (:predicates (p)) (:action))", "domain", "x.pddl")
    for name in GENERATORS:  # every domain we ship passes pddlpy's full grammar
        check_syntax(domain_path(name).read_text(), "domain")
    check_syntax((TABLETOP / "tabletop.pddl").read_text(), "domain")
    for p in TABLETOP_PROBLEMS:
        check_syntax(p.read_text(), "problem")


def _antlr_tokens(text):
    """pddlpy's own lexer: (text, line, column) of the default-channel tokens."""
    from antlr4 import CommonTokenStream, InputStream
    from pddlpy.pddlLexer import pddlLexer
    stream = CommonTokenStream(pddlLexer(InputStream(text)))
    stream.fill()
    return [(t.text, t.line, t.column) for t in stream.tokens if t.type != -1 and t.channel == 0]


def _shipped_pddl_texts():
    texts = [(TABLETOP / "tabletop.pddl").read_text()] + [p.read_text() for p in TABLETOP_PROBLEMS]
    for name in GENERATORS:
        texts.append(domain_path(name).read_text())
        texts += [generate(name, size, seed) for size, seed in ((3, 1), (8, 2))]
    return texts


def test_tokens_are_pddlpys_lexer_tokens_on_every_shipped_file():
    texts = _shipped_pddl_texts()
    texts.append(texts[0].upper())   # keywords and names in capitals
    texts.append("; a comment\n(define (domain d)\t; trailing\r\n (:functions (f) - number)"
                 " (:action a :parameters (?x-1 ?y_2) :precondition (and (>= (f) -1.5) (<= (f) 2)))))")
    for text in texts:
        assert list(tokens(text)) == _antlr_tokens(text)


@pytest.mark.parametrize("text, line, bad", [("(define (domain d)\n (p ?x#y))", 2, "#"),
                                             ("(define (domain d) (:predicates (p ?1)))", 1, "?"),
                                             ("(define (domain d)\n\n (p 1.))", 3, ".")])
def test_characters_outside_pddl_are_a_lexical_error_at_their_position(text, line, bad):
    with pytest.raises(PDDLError, match="lexical error") as e:
        list(tokens(text, "x.pddl"))
    assert (e.value.line, e.value.col) == (line, text.splitlines()[line - 1].index(bad))
    with pytest.raises(Exception):   # pddlpy's lexer rejects them too
        check_syntax(text, "domain")


def test_make_problem_checks_its_input():
    d = load_domain("tabletop")
    objs = {"block1": "block", "block2": "block"}
    p = make_problem(d, objs, [Atom("free"), Atom("ground", "block1")], [Atom("on", "block1", "block2")])
    assert p.init == {("free",), ("ground", "block1")}
    with pytest.raises(PDDLError, match="unknown type 'brick'"):
        make_problem(d, {"b": "brick"}, [], [])
    with pytest.raises(PDDLError, match="undeclared predicate 'stacked'"):
        make_problem(d, objs, [Atom("stacked", "block1")], [])
    with pytest.raises(PDDLError, match="unknown object 'block9'"):
        make_problem(d, objs, [], [Atom("clear", "block9")])
    with pytest.raises(PDDLError, match="takes 2 argument"):
        make_problem(d, objs, [Atom("on", "block1")], [])


def test_problem_to_pddl_round_trips():
    d = load_domain("tabletop")
    p = parse_problem(TABLETOP / "tabletop" / "close_jar.pddl", d)
    again = parse_problem_text(p.to_pddl(), d)
    assert again.init == p.init and again.goal == p.goal and again.objects == p.objects


STORE = """(define (domain store)
  (:requirements :strips :typing)
  (:types hoist surface place area - object
          storearea transitarea - area
          area crate - surface)
  (:predicates (in ?x - (either storearea crate) ?p - place) (at ?h - hoist ?a - area)
               (clear ?s - surface))
  (:action tag :parameters (?x - (either storearea crate) ?p - place ?h - hoist ?a - area)
    :precondition (and (at ?h ?a) (clear ?x)) :effect (in ?x ?p)))
"""


def test_either_types_and_a_type_moved_from_object_to_a_subtype():
    d = parse_domain_text(STORE, "store.pddl")
    # 'area - object' then 'area - surface': area is a surface
    assert d.is_subtype("storearea", "surface") and d.is_subtype("area", "surface")
    u = "(either crate storearea)"
    assert d.predicates["in"] == (u, "place") and d.unions[u] == ("crate", "storearea")
    assert d.is_subtype("crate", u) and d.is_subtype("storearea", u)
    assert not d.is_subtype("transitarea", u) and not d.is_subtype("hoist", u)
    p = parse_problem_text("(define (problem q) (:domain store) (:objects c1 - crate s1 - storearea"
                           " t1 - transitarea h - hoist p - place)"
                           " (:init (at h s1) (clear c1) (clear s1) (clear t1)) (:goal (in c1 p)))", d)
    from planner.instantiate import instantiate
    tagged = {op.args[0] for op in instantiate(d, p).operators}
    assert tagged == {"c1", "s1"}   # the transit area is not in the union
    r = solve(d, p)
    assert r.solved and [str(a) for a in r.plan] == ["(tag c1 p h s1)"]
    with pytest.raises(PDDLError, match="unknown object|is a transitarea"):
        parse_problem_text("(define (problem q) (:domain store) (:objects t1 - transitarea p - place)"
                           " (:init (in t1 p)) (:goal (in t1 p)))", d)


@pytest.mark.parametrize("text, what", [
    (STORE.replace("area crate - surface", "area crate - surface area - place"), "multiple inheritance"),
    (STORE.replace("(either storearea crate)", "(either storearea lorry)", 1), "unknown type 'lorry'"),
    (STORE.replace("(either storearea crate)", "(either)", 1), "expected a type name or (either"),
])
def test_unsupported_or_wrong_typing_is_named(text, what):
    with pytest.raises(PDDLError) as e:
        parse_domain_text(text, "store.pddl")
    assert what in str(e.value) and str(e.value).startswith("store.pddl")

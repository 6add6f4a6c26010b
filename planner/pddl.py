"""PDDL domains and problems: a typed, lifted representation and its reader.

Reading scans pddlpy's token set (PDDL 3.1 names, variables, numbers, keywords; comments dropped;
see `tokens`) and builds the structure here, keeping each token's line and column so every error names
the file, the line and the construct. pddlpy's full grammar check (its ANTLR parser) runs with
``strict=True``; it is off by default because it costs about 0.1 s a file on this machine, and
because pddlpy's own object model is lossy (negated goals come back positive, ``(not (= ..))``
vanishes; see ``shared/notes/planner.md``), so nothing here reads that model.

Supported: ``:strips :typing :negative-preconditions :equality :action-costs`` (costs that are
constants or static functions of the parameters, ``(increase (total-cost) (road-length ?a ?b))``;
with ``(:metric minimize (total-cost))`` an action without a cost effect costs 0, without a
metric every action costs 1, as in Fast Downward); ``(either a b)`` types of parameters and
predicate arguments; constants; conjunctive preconditions and goals of literals and (in)equalities. Anything else
(``or``, ``forall``, ``when``, numeric fluents, durative actions, ...) is rejected by name.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
import re
from functools import lru_cache
from typing import Iterable, Iterator, Mapping, Sequence

from .symbols import Atom, Literal

SUPPORTED_REQUIREMENTS = frozenset({
    ":strips", ":typing", ":negative-preconditions", ":equality", ":action-costs",
})
# Requirement flags of PDDL 1.2-3.1. A flag beyond the supported ones is accepted (IPC files often
# declare :adl for plain STRIPS domains); the constructs it would allow are rejected where used.
KNOWN_REQUIREMENTS = SUPPORTED_REQUIREMENTS | frozenset({
    ":adl", ":disjunctive-preconditions", ":existential-preconditions", ":universal-preconditions",
    ":quantified-preconditions", ":conditional-effects", ":fluents", ":numeric-fluents",
    ":object-fluents", ":durative-actions", ":duration-inequalities", ":continuous-effects",
    ":derived-predicates", ":timed-initial-literals", ":preferences", ":constraints",
    ":domain-axioms", ":action-expansions", ":foreach-expansions", ":dag-expansions",
    ":subgoal-through-axioms", ":safety-constraints", ":expression-evaluation", ":open-world",
    ":true-negation", ":ucpop",
})
ROOT_TYPE = "object"


class PDDLError(ValueError):
    """Bad or unsupported PDDL input; ``str()`` reads ``file:line:col: message``."""

    def __init__(self, message: str, file: str | None = None, line: int | None = None,
                 col: int | None = None) -> None:
        self.message, self.file, self.line, self.col = message, file, line, col
        where = file or "<pddl>"
        if line is not None:
            where += f":{line}" + (f":{col + 1}" if col is not None else "")
        super().__init__(f"{where}: {message}")


# ----------------------------------------------------------------------------------------------
# The lifted representation


@dataclass(frozen=True)
class Condition:
    """A conjunction of literals over terms (variables ``?x`` or object names) and (in)equalities."""

    positive: tuple[tuple[str, ...], ...] = ()   # (predicate, term, ...)
    negative: tuple[tuple[str, ...], ...] = ()
    equal: tuple[tuple[str, str], ...] = ()
    unequal: tuple[tuple[str, str], ...] = ()


@dataclass(frozen=True)
class Schema:
    """An action schema: typed parameters, a conjunctive precondition, add and delete effects."""

    name: str
    parameters: tuple[tuple[str, str], ...]        # (?var, type)
    precondition: Condition
    add: tuple[tuple[str, ...], ...]
    delete: tuple[tuple[str, ...], ...]
    # the (increase (total-cost) X) effects: constants and (function term ...) lookups, summed;
    # () when there is none (cost 0 under a total-cost metric, 1 without one)
    cost: tuple[int | tuple[str, ...], ...] = ()
    line: int | None = None


@dataclass
class Domain:
    name: str
    requirements: frozenset[str]
    types: dict[str, str]                          # type -> parent type ("object" has none)
    constants: dict[str, str]                      # name -> type
    predicates: dict[str, tuple[str, ...]]         # name -> parameter types
    schemas: list[Schema]
    file: str | None = None
    functions: dict[str, tuple[str, ...]] = field(default_factory=dict)   # static numeric
                                                   # functions used for action costs -> types
    unions: dict[str, tuple[str, ...]] = field(default_factory=dict)  # "(either a b)" -> (a, b)

    def schema(self, name: str) -> Schema:
        for s in self.schemas:
            if s.name == name:
                return s
        raise KeyError(name)

    def is_subtype(self, sub: str, sup: str) -> bool:
        if sup in self.unions:
            return any(self.is_subtype(sub, m) for m in self.unions[sup])
        seen = set()
        while sub not in seen:
            if sub == sup:
                return True
            seen.add(sub)
            if sub not in self.types:
                return False
            sub = self.types[sub]
        return False

    def fluent_predicates(self) -> frozenset[str]:
        """Predicates some action changes; the others are static."""
        return frozenset(a[0] for s in self.schemas for a in s.add + s.delete)


@dataclass
class Problem:
    name: str
    domain_name: str
    objects: dict[str, str]                        # name -> type (constants excluded)
    init: frozenset[tuple[str, ...]]               # ground atoms as tuples
    goal: Condition                                # ground conjunction
    file: str | None = None
    metric: bool = False                           # (:metric minimize (total-cost)) given
    numeric: dict[tuple[str, ...], int] = field(default_factory=dict)   # (= (f a b) 5) in :init

    def action_cost(self, schema: Schema, binding: Mapping[str, str]) -> int:
        """What one application of ``schema`` (variables bound by ``binding``) adds to the
        metric: its increase effects under ``(:metric minimize (total-cost))``, else 1 (every
        action costs the same when nothing is minimised, as in Fast Downward)."""
        if not self.metric:
            return 1
        total = 0
        for part in schema.cost:
            if isinstance(part, int):
                total += part
                continue
            key = (part[0],) + tuple(binding.get(t, t) for t in part[1:])
            if key not in self.numeric:
                raise PDDLError(f"action '{schema.name}' costs ({' '.join(key)}), which has no "
                                f"value in :init", self.file)
            total += self.numeric[key]
        return total

    def goal_literals(self) -> tuple[Literal, ...]:
        return tuple(Literal(Atom(a[0], *a[1:])) for a in self.goal.positive) + \
            tuple(Literal(Atom(a[0], *a[1:]), True) for a in self.goal.negative)

    def to_pddl(self) -> str:
        """The problem as PDDL text (for logs and for other planners)."""
        def fmt(atom: Sequence[str]) -> str:
            return "(" + " ".join(atom) + ")"
        by_type: dict[str, list[str]] = {}
        for name, typ in self.objects.items():
            by_type.setdefault(typ, []).append(name)
        objects = " ".join(" ".join(names) + f" - {t}" for t, names in sorted(by_type.items()))
        goal = [fmt(a) for a in self.goal.positive] + [f"(not {fmt(a)})" for a in self.goal.negative]
        goal += [f"(= {a} {b})" for a, b in self.goal.equal]
        goal += [f"(not (= {a} {b}))" for a, b in self.goal.unequal]
        init = "\n    ".join([fmt(a) for a in sorted(self.init)]
                                + [f"(= {fmt(k)} {v})" for k, v in sorted(self.numeric.items())])
        metric = "\n  (:metric minimize (total-cost))" if self.metric else ""
        return (f"(define (problem {self.name}) (:domain {self.domain_name})\n"
                f"  (:objects {objects})\n  (:init\n    {init})\n"
                f"  (:goal (and {' '.join(goal)})){metric})\n")


# ----------------------------------------------------------------------------------------------
# Reading


@dataclass(frozen=True)
class Tok:
    text: str
    line: int
    col: int


class SList(list):
    """A parenthesised list of tokens and lists, remembering where it opened."""

    line: int = 0
    col: int = 0


class _Reader:
    def __init__(self, text: str, file: str | None) -> None:
        self.file = file
        self.text = text
        self.unions: dict[str, tuple[str, ...]] = {}   # the (either ...) types met so far

    def error(self, message: str, at: "Tok | SList | None" = None) -> PDDLError:
        if at is None:
            return PDDLError(message, self.file)
        return PDDLError(message, self.file, at.line, at.col)

    # -- tokens to nested lists --------------------------------------------------------------
    def sexpr(self) -> SList:
        stack: list[SList] = []
        top: SList | None = None
        for text, line, col in tokens(self.text, self.file):
            if text == "(":
                lst = SList()
                lst.line, lst.col = line, col
                if stack:
                    stack[-1].append(lst)
                stack.append(lst)
            elif text == ")":
                if not stack:
                    raise PDDLError("unbalanced ')'", self.file, line, col)
                done = stack.pop()
                if not stack:
                    if top is not None:
                        raise self.error("more than one top-level (define ...) form", done)
                    top = done
            else:
                if not stack:
                    raise PDDLError(f"text outside (define ...): {text!r}", self.file, line, col)
                stack[-1].append(Tok(text.lower(), line, col))
        if stack:
            raise self.error("unbalanced '(': this list is never closed", stack[-1])
        if top is None:
            raise self.error("empty file: expected (define ...)")
        return top

    # -- helpers --------------------------------------------------------------------------------
    def name(self, x, what: str) -> str:
        if not isinstance(x, Tok) or x.text.startswith("?") or x.text.startswith(":"):
            raise self.error(f"expected {what}, found {self.show(x)}", x if isinstance(x, (Tok, SList)) else None)
        return x.text

    @staticmethod
    def show(x) -> str:
        if isinstance(x, Tok):
            return repr(x.text)
        if isinstance(x, SList):
            return "(" + " ".join(_Reader.show(y).strip("'") for y in x) + ")"
        return "nothing"

    def head(self, lst: SList) -> str:
        if not lst or not isinstance(lst[0], Tok):
            raise self.error("expected a keyword or name at the start of this list", lst)
        return lst[0].text

    def typed_list(self, items: Sequence, variables: bool, what: str) -> list[tuple[Tok, str]]:
        """``a b - t c`` -> [(a, t), (b, t), (c, object)]."""
        out: list[tuple[Tok, str]] = []
        pending: list[Tok] = []
        i = 0
        while i < len(items):
            x = items[i]
            if isinstance(x, Tok) and x.text == "-":
                if i + 1 >= len(items):
                    raise self.error(f"'-' without a type in {what}", x)
                t = items[i + 1]
                if isinstance(t, SList):
                    if not (t and isinstance(t[0], Tok) and t[0].text == "either" and len(t) > 1):
                        raise self.error(f"expected a type name or (either type ...) in {what}", t)
                    members = tuple(sorted({self.name(m, "a type name") for m in t[1:]}))
                    typ = "(either " + " ".join(members) + ")"
                    self.unions[typ] = members
                else:
                    typ = self.name(t, "a type name")
                if not pending:
                    raise self.error(f"'- {typ}' with nothing before it in {what}", x)
                out.extend((p, typ) for p in pending)
                pending = []
                i += 2
                continue
            if not isinstance(x, Tok):
                raise self.error(f"unexpected list in {what}", x)
            if variables != x.text.startswith("?"):
                kind = "a variable (?x)" if variables else "a name"
                raise self.error(f"expected {kind} in {what}, found {x.text!r}", x)
            pending.append(x)
            i += 1
        out.extend((p, ROOT_TYPE) for p in pending)
        return out

    # -- conditions -----------------------------------------------------------------------------
    UNSUPPORTED = {
        "or": "disjunctive conditions '(or ...)'", "imply": "'(imply ...)'",
        "exists": "existential conditions '(exists ...)'", "forall": "universal '(forall ...)'",
        "when": "conditional effects '(when ...)'", "increase": "numeric effects",
        "decrease": "numeric effects", "assign": "numeric effects", "scale-up": "numeric effects",
        "scale-down": "numeric effects", ">": "numeric conditions", "<": "numeric conditions",
        ">=": "numeric conditions", "<=": "numeric conditions", "preference": "preferences",
        "at": "timed conditions", "over": "timed conditions",
    }

    def condition(self, x, predicates: Mapping[str, tuple[str, ...]], terms_ok, where: str) -> Condition:
        pos: list = []
        neg: list = []
        eq: list = []
        ne: list = []

        def atom(lst: SList, negated: bool) -> None:
            h = self.head(lst)
            if h == "=":
                if len(lst) != 3:
                    raise self.error("'=' takes exactly two terms", lst)
                a, b = (terms_ok(t, where) for t in lst[1:])
                (ne if negated else eq).append((a, b))
                return
            if h in self.UNSUPPORTED and h not in predicates:
                raise self.error(f"unsupported construct: {self.UNSUPPORTED[h]} in {where}", lst)
            if h in ("and", "not"):
                raise self.error(f"'({h} ...)' is not allowed here in {where}", lst)
            args = tuple(terms_ok(t, where) for t in lst[1:])
            self.check_atom(h, args, predicates, lst, where)
            (neg if negated else pos).append((h,) + args)

        def walk(node) -> None:
            if not isinstance(node, SList):
                raise self.error(f"expected a condition in {where}, found {self.show(node)}", node)
            if not node:  # "()" is the empty conjunction
                return
            h = self.head(node)
            if h == "and":
                for c in node[1:]:
                    walk(c)
            elif h == "not":
                if len(node) != 2 or not isinstance(node[1], SList):
                    raise self.error("'not' takes exactly one atom", node)
                inner = node[1]
                if inner and self.head(inner) in ("and", "not", "or"):
                    raise self.error(f"unsupported construct: '(not ({self.head(inner)} ...))' in {where}", inner)
                atom(inner, True)
            else:
                atom(node, False)

        walk(x)
        return Condition(tuple(dict.fromkeys(pos)), tuple(dict.fromkeys(neg)),
                         tuple(dict.fromkeys(eq)), tuple(dict.fromkeys(ne)))

    def check_atom(self, pred: str, args: tuple, predicates, at, where: str) -> None:
        if pred not in predicates:
            raise self.error(f"undeclared predicate '{pred}' in {where}", at)
        if len(args) != len(predicates[pred]):
            raise self.error(f"predicate '{pred}' takes {len(predicates[pred])} argument(s), "
                             f"given {len(args)} in {where}", at)


# PDDL tokens as pddlpy's ANTLR lexer (pddl.g4) defines them: parentheses; names and keywords
# (a letter, then letters, digits, '-' and '_'), '?'-variables, ':'-keywords, numbers and the
# comparison/arithmetic symbols; whitespace and ';' comments are dropped. ANTLR's Python runtime
# takes about 50 us a token (75 ms a process for the tabletop files, seconds for large IPC
# problems), so tokens are scanned here with one regular expression;
# tests/planner/test_pddl.py checks the stream against pddlpy's lexer on every shipped file.
_SCAN = re.compile(r"(?P<space>[ \t\r\n]+)|(?P<comment>;[^\n]*)"
                   r"|(?P<token>[()]|[?:]?[a-zA-Z][a-zA-Z0-9_-]*|[0-9]+(?:\.[0-9]+)?|[<>]=|[-=*+/<>])"
                   r"|(?P<bad>.)", re.DOTALL)


def tokens(text: str, file: str | None = None) -> Iterator[tuple[str, int, int]]:
    """(text, line, column) of every PDDL token; line 1-based, column 0-based as ANTLR's."""
    line, line_start = 1, 0
    for m in _SCAN.finditer(text):
        kind = m.lastgroup
        if kind == "token":
            yield m.group(), line, m.start() - line_start
        elif kind == "bad":
            raise PDDLError(f"lexical error: unexpected character {m.group()!r}", file, line,
                            m.start() - line_start)
        else:
            nl = m.group().count("\n")
            if nl:
                line += nl
                line_start = m.start() + m.group().rindex("\n") + 1


def _sections(r: _Reader, top: SList, kind: str) -> tuple[str, list[SList]]:
    if not isinstance(top, SList) or len(top) < 2 or r.head(top) != "define":
        raise r.error("expected (define ...)", top)
    hdr = top[1]
    if not isinstance(hdr, SList) or len(hdr) != 2 or r.head(hdr) != kind:
        raise r.error(f"expected ({kind} NAME) after 'define'", hdr if isinstance(hdr, SList) else top)
    name = r.name(hdr[1], f"a {kind} name")
    secs = []
    for s in top[2:]:
        if not isinstance(s, SList) or not s or not isinstance(s[0], Tok):
            raise r.error("expected a section like (:keyword ...)", s if isinstance(s, (Tok, SList)) else top)
        secs.append(s)
    return name, secs


def parse_domain_text(text: str, file: str | None = None, strict: bool = False) -> Domain:
    if strict:
        check_syntax(text, "domain", file)
    r = _Reader(text, file)
    name, secs = _sections(r, r.sexpr(), "domain")
    requirements: set[str] = set()
    types: dict[str, str] = {}
    constants: dict[str, str] = {}
    predicates: dict[str, tuple[str, ...]] = {}
    functions: dict[str, tuple[str, ...]] = {}
    raw_actions: list[SList] = []
    for s in secs:
        key = s[0].text
        if key == ":requirements":
            for t in s[1:]:
                req = r.name(t, "a requirement") if not (isinstance(t, Tok) and t.text.startswith(":")) else t.text
                if req not in KNOWN_REQUIREMENTS:
                    raise r.error(f"unknown requirement '{req}' (supported: "
                                  f"{' '.join(sorted(SUPPORTED_REQUIREMENTS))})", t)
                requirements.add(req)
        elif key == ":types":
            for tok, parent in r.typed_list(s[1:], False, ":types"):
                if tok.text == ROOT_TYPE:
                    continue
                if parent in r.unions:
                    raise r.error(f"type '{tok.text}' declared under an (either ...) type", tok)
                old = types.get(tok.text)
                if old is not None and old != parent and ROOT_TYPE not in (old, parent):
                    raise r.error(f"type '{tok.text}' declared under both '{old}' and '{parent}' "
                                  f"(multiple inheritance is not supported)", tok)
                if old is None or old == ROOT_TYPE:   # 'x - object' and 'x - y': x is a y
                    types[tok.text] = parent
        elif key == ":constants":
            for tok, typ in r.typed_list(s[1:], False, ":constants"):
                constants[tok.text] = typ
        elif key == ":predicates":
            for p in s[1:]:
                if not isinstance(p, SList) or not p:
                    raise r.error("expected (predicate ?x - type ...) in :predicates", p if isinstance(p, (Tok, SList)) else s)
                pname = r.name(p[0], "a predicate name")
                if pname in predicates:
                    raise r.error(f"predicate '{pname}' declared twice", p)
                predicates[pname] = tuple(t for _, t in r.typed_list(p[1:], True, f"predicate '{pname}'"))
        elif key == ":functions":
            items = s[1:]
            for k, f in enumerate(items):
                if isinstance(f, Tok) and f.text == "-":
                    nxt = items[k + 1] if k + 1 < len(items) else None
                    if not (isinstance(nxt, Tok) and nxt.text == "number"):
                        raise r.error("unsupported construct: object fluents (only '- number' "
                                      "functions are supported)", nxt if isinstance(nxt, (Tok, SList)) else f)
                    continue
                if isinstance(f, Tok) and f.text == "number":
                    continue
                if not isinstance(f, SList) or not f:
                    raise r.error("expected (function ?x - type ...) in :functions", f if isinstance(f, (Tok, SList)) else s)
                fname = r.name(f[0], "a function name")
                if fname != "total-cost":
                    functions[fname] = tuple(t for _, t in r.typed_list(f[1:], True, f"function '{fname}'"))
        elif key == ":action":
            raw_actions.append(s)
        elif key in (":durative-action", ":derived", ":constraints"):
            raise r.error(f"unsupported construct: '{key}'", s)
        else:
            raise r.error(f"unknown domain section '{key}'", s)
    # type hierarchy: every parent must be declared (or be 'object'); no cycles
    for parent in [p for p in types.values() if p != ROOT_TYPE and p not in types]:
        types.setdefault(parent, ROOT_TYPE)  # a parent used but not declared, as IPC files do
    for t in types:
        seen, cur = set(), t
        while cur != ROOT_TYPE:
            if cur in seen:
                raise PDDLError(f"type hierarchy has a cycle through '{t}'", file)
            seen.add(cur)
            cur = types.get(cur, ROOT_TYPE)
    known_types = set(types) | {ROOT_TYPE}

    def check_type(t: str, at) -> None:
        for m in r.unions.get(t, (t,)):
            if m not in known_types:
                raise r.error(f"unknown type '{m}'", at)

    def unknown(t: str) -> str | None:
        """The undeclared type in ``t`` (a type or an (either ...) of types), if any."""
        return next((m for m in r.unions.get(t, (t,)) if m not in known_types), None)

    for p, ts in predicates.items():
        for t in ts:
            if unknown(t):
                raise PDDLError(f"predicate '{p}' uses unknown type '{unknown(t)}'", file)
    for c, t in constants.items():
        if t in r.unions:
            raise PDDLError(f"constant '{c}' has an (either ...) type; give it one type", file)
        if t not in known_types:
            raise PDDLError(f"constant '{c}' has unknown type '{t}'", file)
    for f, ts in functions.items():
        for t in ts:
            if unknown(t):
                raise PDDLError(f"function '{f}' uses unknown type '{unknown(t)}'", file)
    schemas = [_parse_action(r, a, predicates, constants, check_type, requirements, functions)
               for a in raw_actions]
    names = [s.name for s in schemas]
    for s, a in zip(schemas, raw_actions):
        if names.count(s.name) > 1:
            raise r.error(f"action '{s.name}' defined twice", a)
    return Domain(name, frozenset(requirements), types, constants, predicates, schemas, file,
                  functions, dict(r.unions))


def _parse_action(r: _Reader, s: SList, predicates, constants, check_type, requirements,
                  functions) -> Schema:
    if len(s) < 2:
        raise r.error("expected (:action NAME ...)", s)
    name = r.name(s[1], "an action name")
    fields: dict[str, object] = {}
    i = 2
    while i < len(s):
        k = s[i]
        if not isinstance(k, Tok) or k.text not in (":parameters", ":precondition", ":effect"):
            raise r.error(f"expected :parameters, :precondition or :effect in action '{name}', "
                          f"found {r.show(k)}", k)
        if i + 1 >= len(s):
            raise r.error(f"{k.text} without a value in action '{name}'", k)
        fields[k.text] = s[i + 1]
        i += 2
    params_raw = fields.get(":parameters", SList())
    if not isinstance(params_raw, SList):
        raise r.error(f":parameters of action '{name}' must be a list", params_raw)
    params = []
    for tok, typ in r.typed_list(params_raw, True, f"parameters of action '{name}'"):
        check_type(typ, tok)
        if any(p == tok.text for p, _ in params):
            raise r.error(f"parameter {tok.text} repeated in action '{name}'", tok)
        params.append((tok.text, typ))
    pnames = {p for p, _ in params}
    where = f"action '{name}'"

    def term(t, where_: str) -> str:
        if not isinstance(t, Tok):
            raise r.error(f"expected a variable or constant in {where_}, found {r.show(t)}", t)
        if t.text.startswith("?"):
            if t.text not in pnames:
                raise r.error(f"unknown variable {t.text} in {where_}", t)
        elif t.text not in constants:
            raise r.error(f"unknown constant '{t.text}' in {where_} (declare it in :constants)", t)
        return t.text

    pre = r.condition(fields.get(":precondition", SList()), predicates, term, f"{where} precondition")
    if (pre.equal or pre.unequal) and ":equality" not in requirements and requirements:
        pass  # accepted: many IPC files use '=' without declaring :equality
    add, dele, cost = [], [], []
    eff = fields.get(":effect", SList())

    def effect(node) -> None:
        if not isinstance(node, SList):
            raise r.error(f"expected an effect in {where}, found {r.show(node)}", node)
        if not node:
            return
        h = r.head(node)
        if h == "and":
            for c in node[1:]:
                effect(c)
            return
        if h == "increase" and len(node) >= 2 and isinstance(node[1], SList) and node[1] \
                and r.head(node[1]) == "total-cost":
            if len(node) != 3:
                raise r.error("expected (increase (total-cost) X), X a non-negative integer or "
                              "(function arg ...)", node)
            v = node[2]
            if isinstance(v, SList):   # a static function of the parameters, e.g. (road-length ?a ?b)
                fname = r.head(v)
                if fname not in functions:
                    raise r.error(f"action cost uses '({fname} ...)', which is not a declared "
                                  f"function (numeric expressions are not supported)", v)
                args = tuple(term(t, f"{where} cost") for t in v[1:])
                if len(args) != len(functions[fname]):
                    raise r.error(f"function '{fname}' takes {len(functions[fname])} argument(s), "
                                  f"given {len(args)} in {where}", v)
                cost.append((fname,) + args)
                return
            try:
                cost_val = float(v.text)
            except ValueError:
                raise r.error(f"action cost must be a number, found {v.text!r}", v) from None
            if cost_val < 0 or cost_val != int(cost_val):
                raise r.error("action cost must be a non-negative integer", v)
            cost.append(int(cost_val))
            return
        negated = h == "not"
        a = node
        if negated:
            if len(node) != 2 or not isinstance(node[1], SList):
                raise r.error("'not' takes exactly one atom", node)
            a = node[1]
            h = r.head(a)
        if h in r.UNSUPPORTED and h not in predicates:
            raise r.error(f"unsupported construct: {r.UNSUPPORTED[h]} in {where} effect", a)
        if h in ("and", "not", "="):
            raise r.error(f"'({h} ...)' is not allowed here in {where} effect", a)
        args = tuple(term(t, f"{where} effect") for t in a[1:])
        r.check_atom(h, args, predicates, a, f"{where} effect")
        (dele if negated else add).append((h,) + args)

    effect(eff)
    return Schema(name, tuple(params), pre, tuple(dict.fromkeys(add)), tuple(dict.fromkeys(dele)),
                  tuple(cost), s.line)


def parse_problem_text(text: str, domain: Domain, file: str | None = None, strict: bool = False) -> Problem:
    if strict:
        check_syntax(text, "problem", file)
    r = _Reader(text, file)
    name, secs = _sections(r, r.sexpr(), "problem")
    dom_name = None
    objects: dict[str, str] = {}
    init_raw = goal_raw = None
    metric = False
    for s in secs:
        key = s[0].text
        if key == ":domain":
            dom_name = r.name(s[1], "a domain name") if len(s) == 2 else None
            if dom_name is None:
                raise r.error("expected (:domain NAME)", s)
            if dom_name != domain.name:
                raise r.error(f"problem is for domain '{dom_name}' but the domain file defines "
                              f"'{domain.name}'", s)
        elif key == ":objects":
            for tok, typ in r.typed_list(s[1:], False, ":objects"):
                if typ.startswith("(either"):
                    raise r.error(f"object '{tok.text}' has an (either ...) type; give it one type", tok)
                if typ != ROOT_TYPE and typ not in domain.types:
                    raise r.error(f"object '{tok.text}' has unknown type '{typ}'", tok)
                if tok.text in domain.constants and domain.constants[tok.text] != typ:
                    raise r.error(f"object '{tok.text}' redeclares a domain constant with another type", tok)
                if tok.text in objects and objects[tok.text] != typ:
                    raise r.error(f"object '{tok.text}' declared twice with different types", tok)
                if tok.text not in domain.constants:
                    objects[tok.text] = typ
        elif key == ":init":
            init_raw = s
        elif key == ":goal":
            if len(s) != 2:
                raise r.error("expected (:goal CONDITION)", s)
            goal_raw = s[1]
        elif key == ":metric":
            body = [r.show(x) for x in s[1:]]
            if body != ["'minimize'", "(total-cost)"]:
                raise r.error("unsupported metric: only (:metric minimize (total-cost))", s)
            metric = True
        elif key == ":requirements":
            continue
        else:
            raise r.error(f"unknown or unsupported problem section '{key}'", s)
    if goal_raw is None:
        raise PDDLError("problem has no (:goal ...)", file)
    every = {**domain.constants, **objects}

    def term(t, where: str) -> str:
        if not isinstance(t, Tok) or t.text.startswith("?"):
            raise r.error(f"expected an object name in {where}, found {r.show(t)}", t)
        if t.text not in every:
            raise r.error(f"unknown object '{t.text}' in {where}", t)
        return t.text

    init: set[tuple[str, ...]] = set()
    numeric: dict[tuple[str, ...], int] = {}
    for a in (init_raw[1:] if init_raw is not None else []):
        if not isinstance(a, SList) or not a:
            raise r.error("expected a ground atom in :init", a if isinstance(a, (Tok, SList)) else init_raw)
        h = r.head(a)
        if h == "=":
            if len(a) == 3 and isinstance(a[1], SList) and a[1] and r.head(a[1]) == "total-cost":
                continue  # (= (total-cost) 0)
            if not (len(a) == 3 and isinstance(a[1], SList) and a[1] and isinstance(a[2], Tok)):
                raise r.error("expected (= (function object ...) number) in :init", a)
            fname = r.head(a[1])
            if fname not in domain.functions:
                raise r.error(f"unsupported construct: numeric fluent '{fname}' in :init "
                              f"(not a declared function)", a)
            args = tuple(term(t, ":init") for t in a[1][1:])
            if len(args) != len(domain.functions[fname]):
                raise r.error(f"function '{fname}' takes {len(domain.functions[fname])} "
                              f"argument(s), given {len(args)} in :init", a)
            try:
                value = float(a[2].text)
            except ValueError:
                raise r.error(f"expected a number for ({fname} ...), found {a[2].text!r}", a[2]) from None
            if value < 0 or value != int(value):
                raise r.error(f"({fname} {' '.join(args)}) = {a[2].text}: action costs must be "
                              f"non-negative integers", a[2])
            numeric[(fname,) + args] = int(value)
            continue
        if h == "not":
            continue  # closed world: a negative initial fact is implied
        if h == "and" or (h == "at" and "at" not in domain.predicates):
            raise r.error(f"unsupported construct '({h} ...)' in :init", a)
        args = tuple(term(t, ":init") for t in a[1:])
        r.check_atom(h, args, domain.predicates, a, ":init")
        init.add((h,) + args)
    goal = r.condition(goal_raw, domain.predicates, term, ":goal")
    prob = Problem(name, dom_name or domain.name, objects, frozenset(init), goal, file, metric,
                   numeric)
    check_types(domain, prob)
    return prob


def check_types(domain: Domain, problem: Problem) -> None:
    """Every argument of an init or goal atom must fit the predicate's declared type."""
    every = {**domain.constants, **problem.objects}
    for where, atoms in ((":init", problem.init), (":goal", problem.goal.positive + problem.goal.negative)):
        for a in atoms:
            for arg, want in zip(a[1:], domain.predicates[a[0]]):
                if not domain.is_subtype(every[arg], want):
                    raise PDDLError(f"in {where}, ({' '.join(a)}): '{arg}' is a {every[arg]}, "
                                    f"not a {want}", problem.file)


def check_syntax(text: str, rule: str, file: str | None = None) -> None:
    """Run pddlpy's full PDDL 3.1 grammar over the text; raise on the first syntax error."""
    from antlr4 import CommonTokenStream, InputStream
    from antlr4.error.ErrorListener import ErrorListener
    from pddlpy.pddlLexer import pddlLexer
    from pddlpy.pddlParser import pddlParser

    class _Raise(ErrorListener):
        def syntaxError(self, recognizer, symbol, line, column, msg, e):
            raise PDDLError(f"syntax error: {msg}", file, line, column)

    lexer = pddlLexer(InputStream(text))
    parser = pddlParser(CommonTokenStream(lexer))
    for x in (lexer, parser):
        x.removeErrorListeners()
        x.addErrorListener(_Raise())
    getattr(parser, rule)()


def _read(path: str | os.PathLike) -> str:
    try:
        with open(path, encoding="utf-8") as f:
            return f.read()
    except OSError as e:
        raise PDDLError(f"cannot read: {e.strerror}", str(path)) from None
    except UnicodeDecodeError as e:
        raise PDDLError(f"not UTF-8 text ({e.reason})", str(path)) from None


def parse_domain(path: str | os.PathLike, strict: bool = False) -> Domain:
    return parse_domain_text(_read(path), str(path), strict)


def parse_problem(path: str | os.PathLike, domain: Domain, strict: bool = False) -> Problem:
    return parse_problem_text(_read(path), domain, str(path), strict)


DOMAINS_DIR = os.path.join(os.path.dirname(__file__), "domains")


@lru_cache(maxsize=16)
def _load_domain_cached(path: str, mtime: float) -> Domain:
    return parse_domain(path)


def load_domain(name_or_path: str = "tabletop") -> Domain:
    """A bundled domain by name (``"tabletop"``) or any domain file; parsed once per process."""
    path = name_or_path
    if not os.path.exists(path):
        bundled = os.path.join(DOMAINS_DIR, f"{name_or_path}.pddl")
        if not os.path.exists(bundled):
            raise PDDLError(f"no such domain file or bundled domain (bundled: "
                            f"{', '.join(sorted(f[:-5] for f in os.listdir(DOMAINS_DIR) if f.endswith('.pddl')))})",
                            name_or_path)
        path = bundled
    path = os.path.abspath(path)
    return _load_domain_cached(path, os.path.getmtime(path))


def make_problem(domain: Domain, objects: Mapping[str, str], init: Iterable[Atom],
                 goal: Iterable[Atom | Literal], name: str = "problem") -> Problem:
    """Build a problem in code: objects (name -> type), the true atoms, a goal of literals."""
    objs: dict[str, str] = {}
    for o, t in objects.items():
        o, t = o.lower(), t.lower()
        if t != ROOT_TYPE and t not in domain.types:
            raise PDDLError(f"object '{o}': unknown type '{t}' (domain types: "
                            f"{', '.join(sorted(domain.types))})", "objects")
        if o not in domain.constants:
            objs[o] = t
    every = {**domain.constants, **objs}

    def tup(a: Atom, where: str) -> tuple[str, ...]:
        if not isinstance(a, Atom):
            raise PDDLError(f"expected an Atom, got {a!r}", where)
        if a.predicate not in domain.predicates:
            raise PDDLError(f"{a}: undeclared predicate '{a.predicate}'", where)
        if len(a.args) != len(domain.predicates[a.predicate]):
            raise PDDLError(f"{a}: '{a.predicate}' takes {len(domain.predicates[a.predicate])} argument(s)", where)
        for x in a.args:
            if x not in every:
                raise PDDLError(f"{a}: unknown object '{x}'", where)
        return (a.predicate,) + a.args

    init_t = frozenset(tup(a, "init") for a in init)
    pos, neg = [], []
    for g in goal:
        lit = g if isinstance(g, Literal) else Literal(g)
        (neg if lit.negated else pos).append(tup(lit.atom, "goal"))
    prob = Problem(name, domain.name, objs, init_t, Condition(tuple(pos), tuple(neg)))
    check_types(domain, prob)
    return prob

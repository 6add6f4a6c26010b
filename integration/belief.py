"""A belief over the symbolic state: a probability for every candidate atom, carried across an episode.

    belief = Belief(objects, model)              # model: a fitted `BeliefModel` (BeliefModel.load)
    belief.update(grounder.ground(obs, ...))     # fuse a reading
    states = belief.states(k=5)                  # the k most likely consistent states, best first
    belief.predict(action, completed=True)       # through the action's PDDL effects
    belief.update(grounder.ground(obs, ...))

*Predict.* An executed action moves its add effects towards true and its delete effects towards
false by how often that action's effects really hold when the executor reports it done (or
failed): p' = r + (1 - r) p for an added atom, (1 - r) p for a deleted one. The domain leaves
what is not local to the arguments to re-grounding (the spatial relations of a moved object, say),
so every other atom that names one of the action's arguments keeps a fitted share c of its
evidence, per predicate: logit p' = logit pi + c (logit p - logit pi); the rest are kept.

*Update.* A reading q (the grounder's calibrated probability, calibrated on data of base rate pi)
is evidence with likelihood ratio (q / (1 - q)) / (pi / (1 - pi)), tempered by the reliability
weight w in [0, 1] of its predicate (and the type of its last argument) for that view:

    logit p' = logit p + w * v * (logit q - logit pi)

so a first reading with w = 1 gives q back, w = 0 ignores the reading (what no camera can see keeps
its prediction), and v is 0 for the atoms of objects inside a container the belief holds closed
(a shut drawer, a lidded jar), for that container's contents, and for the atoms of objects the
reading's cameras did not find (`grounding.grounder.unseen`: their atoms are read from where the
model guesses they are), 1 otherwise (and 1 for the first reading, which has nothing to keep).

*States.* Every state offered keeps the domain's structure: each movable object is held, on the
ground, on one thing or in one container; at most one thing is held and (free) says whether one
is; clear(y) is "not held and nothing on y"; on(x, y) implies above(x, y); in(x, c) excludes
empty(c); left(x, y) is right(y, x) and front(x, y) is behind(y, x). `states(k)` enumerates the
k most likely such states exactly: the supports' joint assignments best first (a lazy walk of
their product, stopped when no later one can enter), each combined with the cheapest flips of
the remaining free atoms.
"""
from __future__ import annotations

import heapq
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Iterable, Mapping

import numpy as np

from planner import Action, Atom, action_effects, load_domain

EPS = 1e-4                   # readings are clipped to [EPS, 1 - EPS]
FLOOR = 1e-6                 # beliefs are clipped to [FLOOR, 1 - FLOOR]
SPATIAL = {"left": "right", "front": "behind"}
CLOSABLE = ("drawer", "jar")  # containers that hide what is in them when closed (not open)


def logit(p):
    return np.log(p) - np.log1p(-p)


def sigmoid(x):
    return 1.0 / (1.0 + np.exp(-x))


@dataclass(frozen=True)
class BeliefModel:
    """The fitted parts of a belief (`integration.fit_belief`, on the fit range): per action name
    how often its effects hold when the executor reports it done, and when it reports it failed;
    per observation key (`view/predicate` or `view/predicate:type`, the type of the atom's last
    argument) the reading's reliability weight; per predicate the base rate the grounder was
    calibrated on. Missing keys take the defaults."""

    effects_done: Mapping[str, float] = field(default_factory=dict)
    effects_failed: Mapping[str, float] = field(default_factory=dict)
    weights: Mapping[str, float] = field(default_factory=dict)
    base_rates: Mapping[str, float] = field(default_factory=dict)
    carry: Mapping[str, float] = field(default_factory=dict)
    default_done: float = 0.95
    default_failed: float = 0.1
    default_weight: float = 1.0
    default_base_rate: float = 0.5
    default_carry: float = 1.0
    fitted_on: str = ""

    def __post_init__(self):
        for name in ("effects_done", "effects_failed", "weights", "base_rates", "carry"):
            for k, v in getattr(self, name).items():
                if not 0.0 <= float(v) <= 1.0:
                    raise ValueError(f"BeliefModel.{name}[{k!r}]: {v} is not in [0, 1]")

    def reliability(self, action: str, completed: bool) -> float:
        table, default = ((self.effects_done, self.default_done) if completed
                          else (self.effects_failed, self.default_failed))
        return float(table.get(action, default))

    def weight(self, view: str, predicate: str, last_type: str | None) -> float:
        for key in ((f"{view}/{predicate}:{last_type}",) if last_type else ()) + (f"{view}/{predicate}",):
            if key in self.weights:
                return float(self.weights[key])
        return self.default_weight

    def base_rate(self, predicate: str) -> float:
        return float(self.base_rates.get(predicate, self.default_base_rate))

    def kept(self, predicate: str) -> float:
        """The share of its evidence an atom naming an executed action's argument keeps."""
        return float(self.carry.get(predicate, self.default_carry))

    def save(self, path: str | Path) -> None:
        from common.files import atomic_write_text
        atomic_write_text(Path(path), json.dumps({"format": FORMAT, **asdict(self)}, indent=1, sort_keys=True))

    @classmethod
    def load(cls, path: str | Path) -> "BeliefModel":
        from common.files import read_json
        data = read_json(Path(path), ValueError)
        if data.pop("format", None) != FORMAT:
            raise ValueError(f"{path}: not a {FORMAT} file")
        try:
            return cls(**data)
        except TypeError as err:
            raise ValueError(f"{path}: {err}") from None


FORMAT = "tampil-belief-model"


@dataclass(frozen=True)
class State:
    """A consistent state the belief offers, with its log-probability under the belief."""
    atoms: frozenset[Atom]
    log_prob: float


class Belief:
    """A probability for every candidate atom (`sim.predicates.all_ground_atoms(objects)`) of one
    episode's objects (name -> PDDL type)."""

    def __init__(self, objects: Mapping[str, str], model: BeliefModel = BeliefModel()):
        from sim.predicates import all_ground_atoms
        self.objects, self.model = dict(objects), model
        self.domain = load_domain("tabletop")
        self.atoms: list[Atom] = all_ground_atoms(self.objects)
        self.index = {a: i for i, a in enumerate(self.atoms)}
        self.pi = np.array([model.base_rate(a.name) for a in self.atoms], float)
        self.p = self.pi.copy()
        self.readings = 0
        self._weights: dict[str, np.ndarray] = {}          # per view: every atom's reading weight
        self._layout()

    # --- structure ---------------------------------------------------------------------------
    def _is(self, name: str, typ: str) -> bool:
        return self.domain.is_subtype(self.objects[name], typ)

    def _layout(self) -> None:
        from sim.objects import KINDS
        containers = {k.pddl_type for k in KINDS.values() if k.container}
        names = sorted(self.objects)
        self.movable = [n for n in names if self._is(n, "movable")]
        self.handled = [n for n in names if self._is(n, "handled")]
        self.containers = [n for n in names if self.objects[n] in containers]
        ix = self.index
        # per movable object: its support atoms, in option order (held, ground, on y..., in c...)
        self.options: dict[str, list[Atom]] = {}
        for x in self.movable:
            opts = [Atom("holding", x), Atom("ground", x)] + [Atom("on", x, y) for y in names if y != x]
            opts += [Atom("in", x, c) for c in self.containers if c != x]
            self.options[x] = opts
        structural = {a for opts in self.options.values() for a in opts}
        structural |= {Atom("holding", h) for h in self.handled} | {Atom("free")}
        structural |= {Atom("clear", y) for y in names}
        # forced false: holding what cannot be held, a movable in what is not a container, a
        # fixture (fixed to the table) on or in anything
        fixtures = [n for n in names if n not in self.movable]
        self.forced_false = sorted({Atom("holding", n) for n in fixtures if n not in self.handled}
                                   | {Atom("in", x, y) for x in self.movable for y in names
                                      if y != x and y not in self.containers}
                                   | {Atom(p, f, y) for f in fixtures for y in names if y != f for p in ("on", "in")},
                                   key=str)
        structural |= set(self.forced_false)
        # free atoms, converse pairs as one variable (their log-probabilities summed)
        self.free_vars: list[tuple[Atom, ...]] = []
        seen = set()
        for a in self.atoms:
            if a in structural or a in seen:
                continue
            if a.name in SPATIAL:
                pair = (a, Atom(SPATIAL[a.name], a.args[1], a.args[0]))
                seen.update(pair)
                self.free_vars.append(pair)
            elif a.name in SPATIAL.values():
                continue                                   # met as the second of its pair
            else:
                seen.add(a)
                self.free_vars.append((a,))
        self._free_ix = [np.array([ix[a] for a in v]) for v in self.free_vars]

    def _last_type(self, atom: Atom) -> str | None:
        return self.objects[atom.args[-1]] if atom.args else None

    # --- predict and update --------------------------------------------------------------------
    def predict(self, action: Action, completed: bool) -> dict:
        """Move the action's effects by its fitted reliability; returns what changed (for the log)."""
        added, deleted = action_effects(self.domain, self.objects, action)
        r = self.model.reliability(action.name, completed)
        changed = {}
        for t, to in [(x, True) for x in sorted(added)] + [(x, False) for x in sorted(deleted - added)]:
            a = Atom(t[0], *t[1:])
            i = self.index.get(a)
            if i is None:
                continue
            before = self.p[i]
            self.p[i] = r + (1.0 - r) * before if to else (1.0 - r) * before
            changed[str(a)] = [round(float(before), 4), round(float(self.p[i]), 4)]
        effects = {Atom(t[0], *t[1:]) for t in added | deleted}
        for i, a in enumerate(self.atoms):
            if a not in effects and any(x in action.args for x in a.args):
                c = self.model.kept(a.name)
                if c < 1.0:
                    pi = self.model.base_rate(a.name)
                    self.p[i] = sigmoid(logit(pi) + c * (logit(self.p[i]) - logit(pi)))
        self.p = np.clip(self.p, FLOOR, 1.0 - FLOOR)
        return {"action": str(action), "completed": completed, "reliability": r, "changed": changed}

    def hidden(self) -> set[Atom]:
        """Atoms no camera can see by the belief's likeliest values: those of an object whose
        likeliest support is in a closed (not open) closable container, and that container's `in`
        and `empty` atoms."""
        shut = [c for c in self.containers if self.objects[c] in CLOSABLE and self.probability(Atom("open", c)) < 0.5]
        inside = set()
        for x in self.movable:
            p = self.p[[self.index[a] for a in self.options[x]]]
            best = self.options[x][int(np.argmax(p))]
            if best.name == "in" and best.args[1] in shut:
                inside.add(x)
        out = set()
        for a in self.atoms:
            if any(x in inside for x in a.args) or (a.name in ("in", "empty") and a.args and a.args[-1] in shut):
                out.add(a)
        return out

    def update(self, probabilities: Mapping[Atom, float], view: str = "scene", unseen: Iterable[str] = ()) -> dict:
        """Fuse one reading (the calibrated probability of every candidate atom it reads: an atom left out
        keeps its prediction, and starts at 0.5 when the first reading leaves it out) seen from `view`, whose
        cameras did not find the objects `unseen` (after the first reading, their atoms keep their
        prediction, as hidden ones do); returns the reading's effect (for the log): the atoms it moved
        by more than 0.05."""
        q = np.array([probabilities.get(a, np.nan) for a in self.atoms], float)
        seen = np.isfinite(q)
        q = np.clip(np.where(seen, q, 0.5), EPS, 1.0 - EPS)
        pi = self.pi
        if view not in self._weights:
            self._weights[view] = np.array([self.model.weight(view, a.name, self._last_type(a)) for a in self.atoms])
        w = self._weights[view].copy()
        if self.readings:
            for a in self.hidden() | self._naming(unseen):
                w[self.index[a]] = 0.0
        w = np.where(seen, w, 0.0)
        if not self.readings:
            self.p[~seen] = 0.5                      # an atom the first reading does not read: nothing known
        before = self.p.copy()
        self.p = np.clip(sigmoid(logit(before) + w * (logit(q) - logit(pi))), FLOOR, 1.0 - FLOOR)
        self.readings += 1
        moved = np.flatnonzero(np.abs(self.p - before) > 0.05)
        return {"view": view, "moved": {str(self.atoms[i]): [round(float(before[i]), 4), round(float(self.p[i]), 4)]
                                        for i in moved}}

    def probability(self, atom: Atom) -> float:
        return float(self.p[self.index[atom]])

    def visible(self, atom: Atom, view: str = "scene", unseen: Iterable[str] = ()) -> bool:
        """Whether a reading from `view` says anything of `atom`: its fitted weight is above 0, the
        belief does not hold it hidden (inside a closed container) and it names none of the objects
        `unseen` that the reading's cameras did not find."""
        if atom not in self.index:
            return False
        w = self.model.weight(view, atom.name, self._last_type(atom))
        return w > 0.0 and atom not in self.hidden() and not set(unseen).intersection(atom.args)

    def _naming(self, objects: Iterable[str]) -> set[Atom]:
        """The candidate atoms that name one of `objects`."""
        objects = set(objects)
        return {a for a in self.atoms if objects.intersection(a.args)} if objects else set()

    def states_given(self, fixed: Mapping[Atom, bool], k: int = 1) -> list[State]:
        """The `k` most likely consistent states in which each atom of `fixed` has its value (what a
        reading saw); fewer, or none, when fewer consistent states have them."""
        return self.states(k, fixed=fixed)

    def probabilities(self) -> dict[Atom, float]:
        return {a: float(p) for a, p in zip(self.atoms, self.p)}

    def doubtful(self, low: float = 0.2, high: float = 0.8) -> dict[Atom, float]:
        """The atoms whose probability lies in [low, high]."""
        return {a: float(p) for a, p in zip(self.atoms, self.p) if low <= p <= high}

    # --- consistent states -----------------------------------------------------------------------
    def states(self, k: int = 1, max_expansions: int = 20000, fixed: Mapping[Atom, bool] | None = None) -> list[State]:
        """The `k` most likely states that keep the domain's structure, best first (fewer when
        there are fewer), each with the values of `fixed` (atom -> value; none: any). Exact unless
        the walk of the supports' assignments passes `max_expansions` (then the best found)."""
        if k < 1:
            raise ValueError(f"k must be >= 1, got {k}")
        fixed = dict(fixed or {})
        if any(fixed.get(a) for a in self.forced_false):
            return []
        L1, L0 = np.log(self.p), np.log1p(-self.p)
        ix = self.index
        const = float(sum(L0[ix[a]] for a in self.forced_false))

        def allowed(a: Atom | None, value: bool = True) -> bool:
            return a is None or fixed.get(a, value) == value
        # variables of the supports: a movable object's option, a handled fixture's holding
        variables = []             # (name, [(unary score, atoms set true, held object or None)] best first)
        for x in self.movable:
            base = sum(L0[ix[a]] for a in self.options[x])
            opts = [(base - L0[ix[a]] + L1[ix[a]], a) for a in self.options[x]
                    if allowed(a) and all(allowed(b, False) for b in self.options[x] if b != a)]
            if not opts:
                return []
            variables.append([(s, a, x if a.name == "holding" else None)
                              for s, a in sorted(opts, key=lambda t: -t[0])])
        for h in self.handled:
            i = ix[Atom("holding", h)]
            opts = [o for o in [(L1[i], Atom("holding", h), h), (L0[i], None, None)]
                    if allowed(Atom("holding", h), o[1] is not None)]
            variables.append(sorted(opts, key=lambda t: -t[0]))
        derived = {a: v for a, v in fixed.items() if a.name in ("clear", "free", "above", "empty")}
        pin = {}                                   # free variable -> its fixed value (never flipped)
        for j, v in enumerate(self.free_vars):
            values = {fixed[a] for a in v if a in fixed}
            if len(values) > 1:
                return []                          # a converse pair fixed to two values: no such state
            if values:
                pin[j] = values.pop()
        names = sorted(self.objects)
        clear_ix = {y: ix[Atom("clear", y)] for y in names}
        free_i = ix[Atom("free")]
        best_couple = max(L1[free_i], L0[free_i]) + sum(max(L1[i], L0[i]) for i in clear_ix.values())

        def coupled(choice) -> tuple[float, set] | None:
            held = [c[2] for c in choice if c[2] is not None]
            if len(held) > 1:
                return None
            chosen = {c[1] for c in choice if c[1] is not None}
            supported = {a.args[1] for a in chosen if a.name == "on"}
            s = L0[free_i] if held else L1[free_i]
            true = set(chosen) | (set() if held else {Atom("free")})
            for y in names:
                clear = y not in supported and y not in held
                s += L1[clear_ix[y]] if clear else L0[clear_ix[y]]
                if clear:
                    true.add(Atom("clear", y))
            forced = set()
            for a in chosen:
                if a.name == "on":
                    forced.add(Atom("above", *a.args))
                elif a.name == "in":
                    forced.add(Atom("empty", a.args[1]))
            for a in forced:
                i = ix[a]
                s += (L1[i] if a.name == "above" else L0[i]) - max(L1[i], L0[i])
            true |= {a for a in forced if a.name == "above"}
            for a, v in derived.items():       # what the supports decide must agree with `fixed`
                if (a.name in ("clear", "free") or a in forced) and (a in true) != v:
                    return None
            return s, true, forced

        # a lazy best-first walk of the product of the variables' sorted options
        def unary(ranks):
            return sum(v[r][0] for v, r in zip(variables, ranks))
        start = tuple(0 for _ in variables)
        heap = [(-unary(start), start, 0)]
        found = []                 # (score, true atoms, forced atoms)
        pops = 0
        while heap and pops < max_expansions:
            neg, ranks, last = heapq.heappop(heap)
            pops += 1
            if len(found) >= k and -neg + best_couple <= found[k - 1][0]:
                break
            got = coupled([v[r] for v, r in zip(variables, ranks)])
            if got is not None:
                s, true, forced = got
                found.append((-neg + s, true, forced))
                found.sort(key=lambda t: -t[0])
                del found[k:]
            for j in range(last, len(variables)):
                if ranks[j] + 1 < len(variables[j]):
                    nxt = ranks[:j] + (ranks[j] + 1,) + ranks[j + 1:]
                    heapq.heappush(heap, (-unary(nxt), nxt, j))
        # each assignment with the cheapest flips of the free atoms it leaves free (a forced one
        # was scored against its best value in `coupled`, so every state adds the same best_all)
        l1_all = np.array([L1[i].sum() for i in self._free_ix])
        l0_all = np.array([L0[i].sum() for i in self._free_ix])
        best_all = float(np.maximum(l1_all, l0_all).sum())
        out = []
        for s, true, forced in found:
            keep = np.array([v[0] not in forced for v in self.free_vars], bool)
            free = [v for v, kept in zip(self.free_vars, keep) if kept]
            l1, l0 = l1_all[keep], l0_all[keep]
            on = l1 >= l0
            cost = np.abs(l1 - l0)
            kept = np.flatnonzero(keep)            # free variable j of this state is self.free_vars[kept[j]]
            pinned = {j: pin[i] for j, i in enumerate(kept) if i in pin}
            for j, value in pinned.items():
                if on[j] != value:
                    on[j] = value
                    s -= cost[j]
            movable = np.array([j for j in range(len(free)) if j not in pinned], int)
            for flip_cost, sub in _cheapest_subsets(cost[movable], k):
                flips = movable[list(sub)]
                value = on.copy()
                value[list(flips)] ^= True
                atoms = set(true) | {a for v, t in zip(free, value) if t for a in v}
                out.append(State(frozenset(atoms), const + s + best_all - flip_cost))
        out.sort(key=lambda st: -st.log_prob)
        return out[:k]

    def to_log(self) -> dict:
        """Every atom's probability (rounded), for the JSON-lines log."""
        return {str(a): round(float(p), 4) for a, p in zip(self.atoms, self.p)}


def _cheapest_subsets(cost: np.ndarray, k: int) -> Iterable[tuple[float, tuple[int, ...]]]:
    """The k index subsets of least total `cost` (non-negative), cheapest first: the empty one,
    then by a heap over sorted costs (each subset extended by the next index or its last moved on)."""
    order = np.argsort(cost, kind="stable")
    c = cost[order]
    yield 0.0, ()
    if not len(c):
        return
    heap = [(float(c[0]), (0,))]
    n = 1
    while heap and n < k:
        total, sub = heapq.heappop(heap)
        yield total, tuple(int(order[i]) for i in sub)
        n += 1
        last = sub[-1]
        if last + 1 < len(c):
            heapq.heappush(heap, (total + float(c[last + 1]), sub + (last + 1,)))
            heapq.heappush(heap, (total - float(c[last]) + float(c[last + 1]), sub[:-1] + (last + 1,)))


def consistent(atoms: Iterable[Atom], objects: Mapping[str, str]) -> list[str]:
    """The structural constraints (module doc) that `atoms` breaks, as sentences (empty: none)."""
    b = Belief(objects)
    s = set(atoms)
    names = sorted(objects)
    out = []
    held = [n for n in names if Atom("holding", n) in s]
    if len(held) > 1:
        out.append(f"holds {len(held)} things: {', '.join(held)}")
    if (Atom("free") in s) == bool(held):
        out.append("(free) disagrees with what is held")
    for x in b.movable:
        n = sum(a in s for a in b.options[x])
        if n != 1:
            out.append(f"{x} has {n} supports (held, ground, on one thing or in one container)")
    for y in names:
        clear = y not in held and not any(Atom("on", x, y) in s for x in names if x != y)
        if (Atom("clear", y) in s) != clear:
            out.append(f"(clear {y}) disagrees with what is on it or held")
    for a in s:
        if a.name == "on" and Atom("above", *a.args) not in s:
            out.append(f"{a} without (above {' '.join(a.args)})")
        if a.name == "in" and Atom("empty", a.args[1]) in s:
            out.append(f"{a} with (empty {a.args[1]})")
        converse = {**SPATIAL, **{v: k for k, v in SPATIAL.items()}}.get(a.name)
        if converse and Atom(converse, a.args[1], a.args[0]) not in s:
            out.append(f"{a} without its converse")
    for a in b.forced_false:
        if a in s:
            out.append(f"{a} cannot hold")
    return out

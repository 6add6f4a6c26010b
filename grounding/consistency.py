"""Making a grounded state consistent with the domain's own definitions (soft logic, no parameters).

The simulator's predicates are not independent (`sim.predicates`): free is "holding nothing",
clear(x) is "not held and nothing on x", ground(x) excludes being held, on or in anything,
on(x, y) implies above(x, y), left/front exclude vertically related pairs, empty(c) excludes an
object in c, and the hand holds at most one object. A grounder scores every atom on its own, so
its state can break them. `consistent` applies the definitions to the probabilities, each rule
a min/max (Goedel) combination that changes an atom only where the atoms it depends on say so
(applied in the order of RULES, each reading the state the rules before it left):

    p = consistent(state, rules=("clear", "above"))     # {predicate: array} -> the same, adjusted

- `on`: on(x, y) <= above(x, y), 1 - clear(y), 1 - ground(x) and 1 - holding(x) (what on implies,
  read backwards: the unary predicates are the surer ones);
- `in`: in(x, y) <= 1 - ground(x), 1 - holding(x) and 1 - empty(y);
- `free`: free is the mean of the grounder's free and 1 - the largest holding (two estimates of one event);
- `single`: every holding but the likeliest is at most 1 - the likeliest;
- `clear`: clear(x) <= 1 - holding(x) and <= 1 - on(y, x) for every y;
- `ground`: ground(x) <= 1 - holding(x), <= 1 - on(x, y) and <= 1 - in(x, y) for every y;
- `over` (only with `positions` and `extents`, the horizontal extent (n, 2, 2) of the part each centre
  was refined to, `grounding.refine.refine_parts`): above(x, y) <= Phi(-d / OVER_SIGMA), d how far x's
  centre lies outside y's extent grown by the simulator's `above_margin` (or y's outside x's, the
  nearer), for pairs whose both extents are known: above needs one over the other's footprint;
- `above`: above(x, y) >= on(x, y);
- `geometry` (only with `positions`, each object's located centre (n, 3) in world metres: the
  grounder's own `locate` output): left/right/front/behind are read off the positions by the
  simulator's definition (`sim.predicates.direction_excess`), Phi(excess / GEOMETRY_SIGMA): the
  classifier's own guesses near the dead band are coin flips, a metric comparison is not;
- `spatial`: left/front(x, y) <= 1 - above(x, y), 1 - above(y, x), 1 - in(x, y), 1 - in(y, x);
- `empty`: empty(c) <= 1 - in(x, c) for every x.

A state is the arrays of one observation's candidate atoms: nullary predicates a scalar, unary
(n,), binary (n, n) over the observation's objects (`arrays` / `atoms_of` convert); missing
entries (the diagonal) are NaN. It reads only the grounder's own outputs: its probabilities and, for
`geometry`, its located positions.
"""
from __future__ import annotations

import math
from typing import Iterable, Mapping, Sequence

import numpy as np

from planner import Atom
from sim.predicates import direction_excess

RULES = ("on", "in", "free", "single", "clear", "ground", "over", "above", "geometry", "spatial", "empty")
DEFAULT_RULES = tuple(r for r in RULES if r not in ("on", "in"))
"""What the learned grounder applies: every rule but `on` and `in`, the set with the best exact state,
macro-F1 and on-F1 on validation scenes (`benchmarks/grounding_consistency.py`; capping on and in by
what they imply costs more true atoms than false ones; `over`: on the second validation split with
refined centres above F1 0.912 -> 0.934, exact state 0.742 -> 0.751)."""
GEOMETRY_SIGMA = 0.015
"""m: the spread of the `geometry` rule's soft threshold: of the spreads tried on validation scenes
(`benchmarks/grounding_consistency.py --sigmas`), the committed
grounder's lowest ECE, its left/right/front/behind NLL within 1.2% of the least (0.02 m)."""
OVER_SIGMA = 0.005
"""m: the spread of the `over` rule's soft footprint edge (set, not tuned: refined centres are off by
under 0.1 cm median, docs/grounding/localisation.md)."""


def parse_rules(text: str) -> tuple[str, ...]:
    """A rule set from its text: `none`, `all`, `default` (DEFAULT_RULES), or rules joined by `+`
    (ValueError naming unknown ones)."""
    named = {"none": (), "all": RULES, "default": DEFAULT_RULES}
    rules = named[text] if text in named else tuple(r for r in text.split("+") if r)
    unknown = [r for r in rules if r not in RULES]
    if unknown or not (rules or text == "none"):
        raise ValueError(f"unknown consistency rule(s) {', '.join(unknown) or repr(text)}; known: none, all, default, "
                         f"{', '.join(RULES)}")
    return rules


def arrays(probabilities: Mapping[Atom, float], names: Sequence[str]) -> dict[str, np.ndarray]:
    """{predicate: scalar, (n,) or (n, n) array} of an observation's atom probabilities (NaN where absent)."""
    slot = {n: i for i, n in enumerate(names)}
    n = len(names)
    out: dict[str, np.ndarray] = {}
    for atom, p in probabilities.items():
        k = len(atom.args)
        a = out.get(atom.name)
        if a is None:
            a = out[atom.name] = np.full((n,) * k, np.nan)
        a[tuple(slot[x] for x in atom.args)] = p
    return out


def atoms_of(state: Mapping[str, np.ndarray], atoms: Iterable[Atom], names: Sequence[str]) -> dict[Atom, float]:
    """The probabilities of `atoms` read back from `state` (the inverse of `arrays`)."""
    slot = {n: i for i, n in enumerate(names)}
    return {a: float(state[a.name][tuple(slot[x] for x in a.args)]) for a in atoms}


def _phi(x: np.ndarray) -> np.ndarray:
    """The standard normal CDF."""
    return 0.5 * (1.0 + np.vectorize(math.erf)(np.asarray(x, float) / math.sqrt(2.0)))


def _rowmax(a: np.ndarray, axis: int) -> np.ndarray:
    """Largest entry along `axis`, ignoring NaN (the diagonal); 0 where there is none."""
    filled = np.where(np.isnan(a), 0.0, a)
    return filled.max(axis=axis) if filled.size else np.zeros(a.shape[1 - axis])


def over(positions: np.ndarray, extents: np.ndarray, margin: float | None = None,
         sigma: float = OVER_SIGMA) -> np.ndarray:
    """(n, n): Phi(-d / sigma), d (m) how far object i's centre (`positions` (n, 3)) lies outside object
    j's horizontal extent (`extents` (n, 2, 2), lowest and highest x, y) grown by `margin` (default: the
    simulator's `above_margin`), along the worse axis; 1 where j's extent is unknown (NaN)."""
    if margin is None:
        from sim.predicates import PredicateConfig
        margin = PredicateConfig().above_margin
    p = np.asarray(positions, float)[:, None, :2]
    e = np.asarray(extents, float)
    mid, half = (e[:, 0] + e[:, 1]) / 2, (e[:, 1] - e[:, 0]) / 2
    outside = (np.abs(p - mid[None]) - half[None] - margin).max(-1)
    return np.where(np.isnan(outside), 1.0, _phi(-np.nan_to_num(outside) / sigma))


def consistent(state: Mapping[str, np.ndarray], rules: Sequence[str] = DEFAULT_RULES,
               positions: np.ndarray | None = None, sigma: float = GEOMETRY_SIGMA,
               extents: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """`state` with the domain's definitions applied (module doc), rules in the order of RULES;
    `positions` (n, 3): where the grounder located each object (the `geometry` and `over` rules need
    them), `sigma` (m): the spread of the geometry rule's soft threshold; `extents` (n, 2, 2): the
    horizontal extent of the part each position was refined to (NaN where none; the `over` rule)."""
    unknown = [r for r in rules if r not in RULES]
    if unknown:
        raise ValueError(f"unknown consistency rule(s) {', '.join(unknown)}; known: {', '.join(RULES)}")
    s = {k: np.array(v, float) for k, v in state.items()}
    has = s.__contains__
    for rule in RULES:
        if rule not in rules:
            continue
        if rule in ("on", "in") and has(rule):
            cap = np.ones_like(s[rule])
            if rule == "on" and has("above"):
                cap = np.fmin(cap, s["above"])
            if rule == "on" and has("clear"):
                cap = np.minimum(cap, 1.0 - s["clear"][None, :])
            if rule == "in" and has("empty"):
                cap = np.minimum(cap, 1.0 - s["empty"][None, :])
            for unary in ("ground", "holding"):
                if has(unary):
                    cap = np.minimum(cap, 1.0 - s[unary][:, None])
            s[rule] = np.where(np.isnan(s[rule]), np.nan, np.minimum(s[rule], cap))
        elif rule == "free" and has("free") and has("holding") and s["holding"].size:
            s["free"] = np.asarray(0.5 * (s["free"] + 1.0 - np.nanmax(s["holding"])))
        elif rule == "single" and has("holding") and s["holding"].size > 1:
            h = s["holding"]
            top = int(np.nanargmax(h))
            cap = 1.0 - h[top]
            others = np.arange(len(h)) != top
            h[others] = np.minimum(h[others], cap)
        elif rule == "clear" and has("clear"):
            cap = np.ones_like(s["clear"])
            if has("holding"):
                cap = np.minimum(cap, 1.0 - s["holding"])
            if has("on"):
                cap = np.minimum(cap, 1.0 - _rowmax(s["on"], 0))
            s["clear"] = np.minimum(s["clear"], cap)
        elif rule == "ground" and has("ground"):
            cap = np.ones_like(s["ground"])
            if has("holding"):
                cap = np.minimum(cap, 1.0 - s["holding"])
            for rel in ("on", "in"):
                if has(rel):
                    cap = np.minimum(cap, 1.0 - _rowmax(s[rel], 1))
            s["ground"] = np.minimum(s["ground"], cap)
        elif rule == "over" and has("above") and positions is not None and extents is not None:
            o = over(positions, extents)                 # 1 where the second's extent is unknown
            s["above"] = np.minimum(s["above"], np.maximum(o, o.T))
        elif rule == "above" and has("above") and has("on"):
            s["above"] = np.where(np.isnan(s["above"]), np.nan, np.fmax(s["above"], s["on"]))
        elif rule == "geometry" and positions is not None:
            excess = direction_excess(np.asarray(positions, float))
            for rel, axis, flip in (("left", "left", False), ("right", "left", True),
                                    ("front", "front", False), ("behind", "front", True)):
                if has(rel):
                    x = excess[axis].T if flip else excess[axis]
                    s[rel] = np.where(np.isnan(s[rel]), np.nan, _phi(x / sigma))
        elif rule == "spatial":
            related = [np.nan_to_num(s[r], nan=0.0) for r in ("above", "in") if has(r)]
            if related:
                vertical = np.maximum.reduce([np.maximum(r, r.T) for r in related])
                for rel in ("left", "right", "front", "behind"):
                    if has(rel):
                        s[rel] = np.minimum(s[rel], 1.0 - vertical)
        elif rule == "empty" and has("empty") and has("in"):
            s["empty"] = np.minimum(s["empty"], 1.0 - _rowmax(s["in"], 0))
    return s


def on_scores(s: Mapping[str, np.ndarray], cache, rules: Sequence[str] = DEFAULT_RULES,
              sigma: float = GEOMETRY_SIGMA) -> np.ndarray:
    """The probabilities of score rows `s` (`grounding.evaluate.score` over frame cache `cache`) after
    `rules`, observation by observation (with `s["located"]`, (observations, N, 3) indexed by
    observation, the `geometry` rule reads the grounder's positions, and with `s["extents"]` too,
    (observations, N, 2, 2) from `grounding.refine.refine_cached`, the `over` rule; without them, those
    rules do nothing)."""
    p = np.array(s["p"], float)
    if not rules:
        return p
    templates = {}
    bounds = np.flatnonzero(np.diff(s["obs"])) + 1
    for lo, hi in zip(np.r_[0, bounds], np.r_[bounds, len(p)]):
        e = cache.episode_of(int(s["obs"][lo]))
        if e not in templates:
            ep = cache.episodes[e]
            atoms = [Atom.parse(a) for a in ep["atoms"]]
            objs = list(ep["objects"])
            slot = {o: i for i, o in enumerate(objs)}
            templates[e] = (len(objs), [(a.name, tuple(slot[x] for x in a.args)) for a in atoms])
        n, rows = templates[e]
        state: dict[str, np.ndarray] = {}
        for (name, idx), q in zip(rows, p[lo:hi]):
            a = state.get(name)
            if a is None:
                a = state[name] = np.full((n,) * len(idx), np.nan)
            a[idx] = q
        located, extents = s.get("located"), s.get("extents")
        m = int(s["obs"][lo])
        new = consistent(state, rules, None if located is None else located[m, :n], sigma,
                         None if extents is None else extents[m, :n])
        p[lo:hi] = [new[name][idx] for name, idx in rows]
    return p

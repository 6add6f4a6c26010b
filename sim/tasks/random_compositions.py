"""Random compositions: seeded, versioned goals of 2-4 atoms over the eleven tasks' objects.

    from sim.tasks import CURRENT_VERSION, get_task, random_composition
    task = random_composition(9_000_003)        # the Task named random-v1-9000003
    task is get_task("random-v1-9000003")       # the name rebuilds it (version and seed)
    scene = task.scene(seed)                    # as every task: poses and colours from the episode's seed
    task.goal(scene); task.start_atoms(scene)   # the goal; the symbolic start state the layout makes

A composition is one to four *skills* (`SKILLS`), each with objects of its own and one to three
goal atoms: blocks into a bowl, a block into a drawer that is opened first, a tower of three or
four blocks, a lid screwed on a jar, a pour (then, maybe, the poured cup onto a pad), a sweep (the
broom held at the end), buttons pressed, a tap turned on, a block slid onto a pad, the steak off
the grill, the bottle into the rack, a block lifted over a marker, two stacked blocks stacked the
other way. Every choice comes
from the composition's seed and the generator's version (`CURRENT_VERSION`; a change that alters
any composition of a version is a new version). A draw is kept when its scene places (the
composition's own seed, `Composition`'s placement retries) and the planner reaches its goal from
`start_atoms`; otherwise the next draw of the same seed is taken.

Layouts reuse the hand-written ones: the sweep's (`sim.tasks.library.sweep_layout`) first, its way
kept free; the wide drawer of `ComposeDrawerThenPut` where `OpenDrawer` reaches it, the room it
opens into kept free; a slide's pad where the push's way is clear (`Layout.pad_for_push`, as
`ComposeKitchen`); the pour's cups filled as `PourFromCupToCup`; the steak on the grill as
`MeatOffGrill`; a tower's base and a pour's target with more room; every other object where the
random scene put it unless that is taken.
"""
from __future__ import annotations

import functools
import re
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from planner import Atom, Literal
from sim.scene import TABLE_X, TABLE_Y, WORKSPACE_X, WORKSPACE_Y, SceneSpec, opening_room
from sim.tasks.base import Task, TaskError, plan_from, replace_object
from sim.tasks.compositions import ComposeDrawerThenPut, ComposeKitchen, Composition, Layout, _stack
from sim.tasks.library import L, MeatOffGrill, OpenDrawer, PourFromCupToCup, fill_cups, sweep_layout

CURRENT_VERSION = 1
"""The generator version `random_composition` draws by default; benchmarks record it."""
VERSIONS = (1,)
PREFIX = "random"
_NAME = re.compile(r"^random-v(\d+)-(\d+)$")


@dataclass(frozen=True)
class GeneratorConfig:
    """The generator's constants (version 1's; another value is another version)."""

    atoms: tuple[int, int] = (2, 4)            # goal atoms, inclusive
    max_objects: int = 8                        # objects of the goal's skills (the steak and chicken aside)
    max_room: int = 5                           # sum of the skills' `room`
    draws: int = 100                            # draws of one seed before giving up (none has needed many)
    sweep_clearance: float = 0.10               # m from the broom's way to another footprint: half its head + 3 cm
    drawer_reach: tuple[float, float] = OpenDrawer.reach
    movable_margin: float = 0.01                # m more around a movable's footprint (the hand's fingers)
    roomy_margin: float = 0.05                  # m more around a tower's base and a pour's target: the hand's
                                                # body (20 cm across) passes beside a tall tower, the poured cup
    place_tries: int = 400                      # random poses tried for one object


CONFIG = GeneratorConfig()


# ----------------------------------------------------------------------------------------------
# Skills: each adds its objects and goal atoms


class Names:
    """Object names as `sim.scene.random_scene` gives them: kind + its count so far."""

    def __init__(self):
        self.kinds: list[str] = []

    def add(self, kind: str) -> str:
        self.kinds.append(kind)
        return f"{kind}{self.kinds.count(kind)}"


@dataclass(frozen=True)
class Part:
    """One skill's share of a composition: its objects (in scene order), goal and layout needs."""

    skill: str
    kinds: tuple[str, ...]
    goal: tuple[Literal, ...]
    stacks: tuple[tuple[str, ...], ...] = ()     # stacked at the start, bottom first
    pour: tuple[str, str] | None = None          # (source, target) cups
    slide: tuple[str, str] | None = None         # (block, pad): the pad placed for a push
    sweep: tuple[str, str, str] | None = None    # (broom, debris, dustpan)
    drawer: str | None = None                    # a wide drawer, placed where it opens
    grill: str | None = None                     # the steak and chicken start on it
    roomy: tuple[str, ...] = ()                  # placed with `roomy_margin` (a tower's base, a pour's target)


@dataclass(frozen=True)
class Skill:
    """A template: `draw(rng, names, atoms_left)` -> a Part with at most `atoms_left` atoms."""

    name: str
    min_atoms: int
    draw: Callable[[np.random.Generator, Names, int], Part]
    weight: float = 1.0
    room: int = 1            # how much of the table it takes (the big fixtures more)
    holds: bool = False      # its plan ends holding something (one such skill a composition)


def _bowl(rng, names, left):
    bowl = names.add("bowl")
    n = int(rng.integers(1, min(2, left) + 1))
    blocks = [names.add("block") for _ in range(n)]
    return Part("bowl", ("bowl",) + ("block",) * n, tuple(L("in", b, bowl) for b in blocks))


def _drawer(rng, names, left):
    drawer, block = names.add("drawer"), names.add("block")
    return Part("drawer", ("drawer", "block"), (L("open", drawer), L("in", block, drawer)), drawer=drawer)


def _tower(rng, names, left):
    n = int(rng.integers(3, min(4, left + 1) + 1))
    blocks = [names.add("block") for _ in range(n)]
    return Part(f"tower{n}", ("block",) * n, tuple(L("on", blocks[i + 1], blocks[i]) for i in range(n - 1)),
                roomy=(blocks[0],))


def _jar(rng, names, left):
    lid, jar = names.add("lid"), names.add("jar")
    return Part("jar", ("lid", "jar"), (L("on", lid, jar), L("open", jar, negated=True)))


def _pour(rng, names, left):
    """Variants: both cups' states (as pour_from_cup_to_cup), the poured cup put on a pad
    (as compose_pour_then_place), or only the target's."""
    source, target = names.add("cup"), names.add("cup")
    variant = int(rng.integers(0, 3)) if left >= 2 else 2
    poured = L("empty", target, negated=True)
    if variant == 0:
        return Part("pour", ("cup", "cup"), (poured, L("empty", source)), pour=(source, target), roomy=(target,))
    if variant == 1:
        pad = names.add("pad")
        return Part("pour_then_place", ("cup", "cup", "pad"), (poured, L("on", source, pad)), pour=(source, target),
                    roomy=(target,))
    return Part("pour", ("cup", "cup"), (poured,), pour=(source, target), roomy=(target,))


def _sweep(rng, names, left):
    """The broom held at the end: the debris could be picked and put in instead, one action more."""
    broom, debris, pan = names.add("broom"), names.add("debris"), names.add("dustpan")
    return Part("sweep", ("broom", "debris", "dustpan"), (L("in", debris, pan), L("holding", broom)),
                sweep=(broom, debris, pan))


def _buttons(rng, names, left):
    n = int(rng.integers(1, min(2, left) + 1))
    buttons = [names.add("button") for _ in range(n)]
    return Part("button", ("button",) * n, tuple(L("open", b) for b in buttons))


def _tap(rng, names, left):
    return Part("tap", ("tap",), (L("open", names.add("tap")),))


def _slide(rng, names, left):
    block, pad = names.add("block"), names.add("pad")
    return Part("slide", ("block", "pad"), (L("on", block, pad),), slide=(block, pad))


def _grill(rng, names, left):
    grill = names.add("grill")
    return Part("grill", ("grill",), (L("ground", "steak1"),), grill=grill)


def _rack(rng, names, left):
    bottle, rack = names.add("bottle"), names.add("rack")
    return Part("rack", ("bottle", "rack"), (L("in", bottle, rack),))


def _lift(rng, names, left):
    block, marker = names.add("block"), names.add("marker")
    return Part("lift", ("block", "marker"), (L("holding", block), L("above", block, marker)))


def _restack(rng, names, left):
    low, high = names.add("block"), names.add("block")
    return Part("restack", ("block", "block"), (L("on", low, high),), stacks=((low, high),))


SKILLS = (
    Skill("bowl", 1, _bowl), Skill("drawer", 2, _drawer, room=3), Skill("tower", 2, _tower, weight=2.0),
    Skill("jar", 2, _jar), Skill("pour", 1, _pour, weight=1.5, room=2), Skill("sweep", 2, _sweep, weight=2.5, room=4, holds=True),
    Skill("button", 1, _buttons), Skill("tap", 1, _tap), Skill("slide", 1, _slide), Skill("grill", 1, _grill, room=2),
    Skill("rack", 1, _rack), Skill("lift", 2, _lift, holds=True), Skill("restack", 1, _restack),
)
"""Version 1's skills, in drawing order."""


# ----------------------------------------------------------------------------------------------
# Recipes and their tasks


@dataclass(frozen=True)
class Recipe:
    """What a draw chose: the parts, in order (their objects are the scene's, in that order)."""

    version: int
    seed: int
    parts: tuple[Part, ...]
    name: str = field(init=False)

    def __post_init__(self):
        object.__setattr__(self, "name", task_name(self.seed, self.version))

    @property
    def kinds(self) -> tuple[str, ...]:
        return tuple(k for p in self.parts for k in p.kinds)

    @property
    def goal(self) -> tuple[Literal, ...]:
        return tuple(g for p in self.parts for g in p.goal)

    @property
    def skills(self) -> tuple[str, ...]:
        return tuple(p.skill for p in self.parts)


class RandomComposition(Composition):
    """A drawn composition: a `Composition` whose kinds, goal and layout come from its `Recipe`."""

    def __init__(self, recipe: Recipe, config: GeneratorConfig = CONFIG):
        self.recipe, self.config = recipe, config
        self.name = recipe.name
        self.version, self.seed = recipe.version, recipe.seed
        self.kinds = recipe.kinds
        pours = any(p.pour for p in recipe.parts)
        self.reach = PourFromCupToCup.reach if pours else Task.reach   # the cups' side grasp needs room
        self.description = "; ".join(f"{p.skill}: {' '.join(map(str, p.goal))}" for p in recipe.parts)

    def goal(self, scene):
        return list(self.recipe.goal)

    def arrange(self, scene: SceneSpec, seed: int) -> SceneSpec:
        """The random scene rearranged: sweep, drawer, slides, then the rest (biggest first, where the
        random scene put each unless taken); then the start stacks, the meat and the cups' particles."""
        c, where = self.config, f"{self.name}(seed={seed})"
        rng = np.random.default_rng([seed, 43])
        parts = self.recipe.parts
        for p in parts:
            if p.drawer:
                scene = replace_object(scene, p.drawer, size=ComposeDrawerThenPut.drawer_size)
        layout = Layout(scene, ComposeKitchen.clearance, ComposeKitchen.low)
        for p in parts:
            if p.sweep:
                poses, way = sweep_layout(scene, rng, self.reach, where, *p.sweep)
                for name, pose in poses.items():
                    if not layout.put(name, pose.x, pose.y, pose.yaw):
                        raise TaskError(f"{where}: the sweep's objects overlap")
                layout.keep_free(way, c.sweep_clearance)
        for p in parts:
            if p.drawer:
                yaw = scene.object(p.drawer).pose.yaw
                if not self._place(layout, p.drawer, rng, c.drawer_reach, yaw=yaw, first=False):
                    raise TaskError(f"{where}: no place for {p.drawer}")
                room = [(centre[None], r) for centre, r in opening_room(layout.scene)]
                if not all(layout.way_clear(points, r, exclude=(p.drawer,)) for points, r in room):
                    raise TaskError(f"{where}: no room to open {p.drawer}")
                for points, r in room:
                    layout.keep_free(points, r)
        stacked = {n for p in parts for s in p.stacks for n in s[1:]}
        pads = {p.slide[1]: p.slide[0] for p in parts if p.slide}
        slides = [p.slide[0] for p in parts if p.slide]
        rest = [o.name for o in layout.scene.objects if o.name not in layout.placed and o.name not in stacked
                and o.name not in pads and o.name not in slides]
        rest.sort(key=lambda n: -float(np.prod(layout.prints[n][1] - layout.prints[n][0])))
        for name in slides + rest:
            if not self._place(layout, name, rng, self.reach, pad=next((q for q, b in pads.items() if b == name), None)):
                raise TaskError(f"{where}: no place for {name}")
        scene = layout.scene
        for p in parts:
            for s in p.stacks:
                scene = _stack(scene, list(s))
            if p.pour:
                scene = fill_cups(scene, seed, *p.pour)
            if p.grill:
                scene = MeatOffGrill().arrange(scene, seed)
        return scene

    def _place(self, layout: Layout, name: str, rng, reach, yaw: float | None = None, first: bool = True,
               pad: str | None = None) -> bool:
        """Put `name` where the random scene had it (`first`) or at one of `place_tries` random poses in
        `reach` on the table; with `pad`, also that pad where the push from `name` is clear."""
        c = self.config
        spec = layout.scene.object(name)
        movable = spec.kind_info.movable
        roomy = any(name in p.roomy for p in self.recipe.parts)
        margin = c.roomy_margin if roomy else c.movable_margin if movable else 0.0
        for k in range(c.place_tries + 1):
            if k == 0:
                if not first:
                    continue
                x, y, w = spec.pose.x, spec.pose.y, spec.pose.yaw
            else:
                x, y = rng.uniform(*WORKSPACE_X), rng.uniform(*WORKSPACE_Y)
                w = yaw if yaw is not None else (rng.uniform(-np.pi, np.pi) if movable else rng.uniform(-np.pi / 6, np.pi / 6))
            if not reach[0] <= np.hypot(x, y) <= reach[1]:
                continue
            rect = layout.rectangle(name, x, y, w, margin)
            if not (np.all((rect[:, 0] >= TABLE_X[0]) & (rect[:, 0] <= TABLE_X[1])) and np.all(np.abs(rect[:, 1]) <= TABLE_Y)):
                continue
            if not layout.put(name, x, y, w, margin):
                continue
            if pad is None or layout.pad_for_push(name, pad, rng, ComposeKitchen.distance):
                return True
            layout.remove(name)
        return False

    def start_atoms(self, scene: SceneSpec) -> frozenset[Atom]:
        """The symbolic start state the layout makes (spatial relations left out: no action needs
        them): the hand free; the start stacks and the meat on the grill; the rest on the table;
        containers without particles empty; every jar open; every joint closed."""
        under: dict[str, list[str]] = {}
        for p in self.recipe.parts:
            for s in p.stacks:
                for i, name in enumerate(s[1:], 1):
                    under[name] = list(s[:i])
        for o in scene.objects:
            if o.kind in ("steak", "chicken"):
                under[o.name] = [p.grill for p in self.recipe.parts if p.grill]
        atoms = {Atom("free")}
        supports = {below[-1] for below in under.values()}
        for o in scene.objects:
            if o.name in under:
                atoms.add(Atom("on", o.name, under[o.name][-1]))
                atoms.update(Atom("above", o.name, b) for b in under[o.name])
            else:
                atoms.add(Atom("ground", o.name))
            if o.name not in supports:
                atoms.add(Atom("clear", o.name))
            if o.kind_info.container and o.particles == 0:
                atoms.add(Atom("empty", o.name))
            if o.kind == "jar" or (o.joint or 0.0) >= 0.5:
                atoms.add(Atom("open", o.name))
        return frozenset(atoms)


# ----------------------------------------------------------------------------------------------
# Drawing


def task_name(seed: int, version: int = CURRENT_VERSION) -> str:
    """`random-v<version>-<seed>`: the name that rebuilds the composition."""
    return f"{PREFIX}-v{version}-{seed}"


def parse_name(name: str) -> tuple[int, int] | None:
    """(version, seed) of a random composition's name; None when `name` is not one."""
    m = _NAME.match(name)
    return (int(m.group(1)), int(m.group(2))) if m else None


def draw(seed: int, version: int = CURRENT_VERSION, config: GeneratorConfig = CONFIG):
    """The recipes of `seed`, in order: the first that is feasible is its composition."""
    if version not in VERSIONS:
        raise ValueError(f"random compositions: unknown generator version {version} (versions: "
                         f"{', '.join(map(str, VERSIONS))})")
    if seed < 0:
        raise ValueError(f"random compositions: the seed must be >= 0, got {seed}")
    rng = np.random.default_rng([seed, 41, version])
    weights = np.array([s.weight for s in SKILLS])
    while True:
        target = int(rng.integers(config.atoms[0], config.atoms[1] + 1))
        names, parts, used, room = Names(), [], set(), 0
        atoms = 0
        while atoms < target:
            holding = any(s.holds for s in SKILLS if s.name in used)
            ok = np.array([s.name not in used and s.min_atoms <= target - atoms and room + s.room <= config.max_room
                           and not (s.holds and holding) for s in SKILLS])
            if not ok.any():
                break
            p = weights * ok
            skill = SKILLS[int(rng.choice(len(SKILLS), p=p / p.sum()))]
            part = skill.draw(rng, names, target - atoms)
            used.add(skill.name)
            room += skill.room
            parts.append(part)
            atoms += len(part.goal)
        if atoms >= config.atoms[0] and len(names.kinds) <= config.max_objects:
            yield Recipe(version, seed, tuple(parts))


def feasible(task: RandomComposition) -> bool:
    """Whether the composition's own seed gives a scene and the planner a plan from its start state."""
    try:
        scene = task.scene(task.seed)
        plan_from(task, scene, task.start_atoms(scene), time_limit=5.0)
    except TaskError:
        return False
    return True


def compose(seed: int, version: int = CURRENT_VERSION) -> RandomComposition:
    """The random composition of `seed` and generator `version`, built anew (`random_composition`: cached)."""
    for k, recipe in enumerate(draw(seed, version)):
        task = RandomComposition(recipe)
        if feasible(task):
            return task
        if k + 1 >= CONFIG.draws:
            raise TaskError(f"{task_name(seed, version)}: no feasible draw in {CONFIG.draws}")
    raise AssertionError("unreachable")


def random_composition(seed: int, version: int = CURRENT_VERSION) -> RandomComposition:
    """The random composition of `seed` and generator `version` (the same for the same pair)."""
    return _cached(int(seed), int(version))


@functools.lru_cache(maxsize=1024)
def _cached(seed: int, version: int) -> RandomComposition:
    return compose(seed, version)


def by_name(name: str) -> RandomComposition:
    """The composition a name (`task_name`) stands for; KeyError when it names none."""
    parsed = parse_name(name)
    if parsed is None or parsed[0] not in VERSIONS:
        raise KeyError(f"unknown task {name!r}: a random composition is named {PREFIX}-v<version>-<seed> "
                       f"(versions: {', '.join(map(str, VERSIONS))})")
    return random_composition(parsed[1], parsed[0])

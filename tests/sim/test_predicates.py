"""The symbolic state on hand-built snapshots where the truth is known (no physics in the loop)."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from planner.pddl import load_domain, parse_problem
from planner.symbols import Atom
from sim.predicates import (RULES, PredicateConfig, all_ground_atoms,
                            domain_vocabulary, objects_of, scene_geometry, state_vector,
                            true_atoms, truth_arrays)
from sim.snapshot import ObjectState, WorldSnapshot

PROBLEMS = Path(__file__).resolve().parents[2] / "planner" / "domains" / "tabletop"
SPATIAL = {"left", "right", "front", "behind"}
CONTAINERS = {"cup", "bowl", "dustpan", "rack", "drawer", "jar"}
BLOCK = (0.05, 0.05, 0.05)


def rot(axis: str, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    i, j = {"x": (1, 2), "y": (2, 0), "z": (0, 1)}[axis]
    R = np.eye(3)
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


def obj(name: str, kind: str, xy, size=BLOCK, *, z: float | None = None, R=None, joint=None,
        particles: int = 0, container: bool | None = None) -> ObjectState:
    """An object of the given full size; by default standing on the table (z = half height)."""
    half = np.asarray(size, float) / 2
    pose = np.eye(4)
    pose[:3, :3] = np.eye(3) if R is None else R
    pose[:3, 3] = (xy[0], xy[1], half[2] if z is None else z)
    if joint is None and kind in {"drawer", "tap", "button"}:
        joint = 0.0
    return ObjectState(name, kind, pose, half, joint=joint, particles=particles,
                       container=kind in CONTAINERS if container is None else container)


def on_top(name: str, kind: str, base: ObjectState, size=BLOCK, dxy=(0.0, 0.0), **kw) -> ObjectState:
    """An upright object resting on `base`'s top, offset by dxy."""
    z = base.position[2] + base.half_extents[2] + size[2] / 2
    return obj(name, kind, base.position[:2] + np.asarray(dxy), size, z=z, **kw)


def touching(objects: list[ObjectState], table_height: float = 0.0, gap: float = 1e-3):
    """Contacts of axis-aligned boxes that overlap or lie within `gap` (test helper; rotated
    objects need their contacts given)."""
    out = set()
    lo = {o.name: o.position - o.half_extents for o in objects}
    hi = {o.name: o.position + o.half_extents for o in objects}
    for a in objects:
        if lo[a.name][2] <= table_height + gap:
            out.add(frozenset((a.name, "table")))
        for b in objects:
            if a.name < b.name and np.all(lo[a.name] <= hi[b.name] + gap) \
                    and np.all(lo[b.name] <= hi[a.name] + gap):
                out.add(frozenset((a.name, b.name)))
    return frozenset(out)


def moved(o: ObjectState, dx: float = 0.0, dy: float = 0.0, dz: float = 0.0) -> ObjectState:
    pose = o.pose.copy()
    pose[:3, 3] += (dx, dy, dz)
    return dataclasses.replace(o, pose=pose)


def scene(*objects: ObjectState, held=(), contacts=None, table_height: float = 0.0) -> WorldSnapshot:
    objs = list(objects)
    pairs = touching(objs, table_height) if contacts is None else frozenset(map(frozenset, contacts))
    return WorldSnapshot({o.name: o for o in objs}, pairs, frozenset(held), table_height)


def atoms(*texts: str) -> set[Atom]:
    return {Atom.parse(t) for t in texts}


def of(pred: str, result) -> set[str]:
    return {str(a) for a in result if a.predicate == pred}


# ----------------------------------------------------------------------------------------------
# Stacking, support and height


def test_two_stacked_blocks():
    a = obj("a", "block", (0.5, 0.0))
    b = on_top("b", "block", a, dxy=(0.01, -0.01))
    s = true_atoms(scene(a, b))
    assert atoms("(on b a)", "(above b a)", "(ground a)", "(clear b)", "(free)") <= s
    assert not atoms("(on a b)", "(above a b)", "(ground b)", "(clear a)") & s
    assert not s & {Atom(p, x, y) for p in SPATIAL for x, y in (("a", "b"), ("b", "a"))}


def test_on_needs_contact_support_and_level():
    a = obj("a", "block", (0.5, 0.0))
    b = on_top("b", "block", a)
    assert Atom("on", "b", "a") not in true_atoms(scene(a, b, contacts=[("a", "table")]))
    # hanging over the edge: the centre is outside a's footprint grown by the margin
    over_edge = on_top("b", "block", a, dxy=(0.0, 0.037))
    s = true_atoms(scene(a, over_edge))
    assert Atom("on", "b", "a") not in s and Atom("above", "b", "a") not in s
    within = on_top("b", "block", a, dxy=(0.0, 0.033))
    assert Atom("on", "b", "a") in true_atoms(scene(a, within))
    # 2 cm above a's top and touching it (impossible, but it isolates the height test)
    lifted = moved(on_top("b", "block", a), dz=0.02)
    s = true_atoms(scene(a, lifted, contacts=[("a", "b"), ("a", "table")]))
    assert Atom("on", "b", "a") not in s and Atom("above", "b", "a") in s


def test_three_level_stack_above_is_transitive():
    a = obj("a", "block", (0.5, 0.0))
    b = on_top("b", "block", a)
    c = on_top("c", "block", b)
    s = true_atoms(scene(a, b, c))
    assert of("on", s) == {"(on b a)", "(on c b)"}
    assert of("above", s) == {"(above b a)", "(above c b)", "(above c a)"}
    assert of("clear", s) == {"(clear c)"} and of("ground", s) == {"(ground a)"}


def test_blocks_side_by_side_touching_are_not_stacked():
    a = obj("a", "block", (0.5, 0.0))
    b = obj("b", "block", (0.5, 0.05))
    assert frozenset(("a", "b")) in touching([a, b])
    s = true_atoms(scene(a, b))
    assert atoms("(ground a)", "(ground b)", "(clear a)", "(clear b)", "(left a b)", "(right b a)") <= s
    assert not of("on", s) | of("above", s) | of("front", s) | of("behind", s)


def test_thin_pad_supports_a_block_that_is_then_not_on_the_ground():
    pad = obj("pad1", "pad", (0.5, 0.0), (0.1, 0.1, 0.004))
    b = on_top("b", "block", pad)
    assert abs(b.position[2] - 0.025) < 0.01  # within ground_tol of the table, yet on the pad
    s = true_atoms(scene(pad, b))
    assert atoms("(on b pad1)", "(above b pad1)", "(ground pad1)", "(clear b)") <= s
    assert not atoms("(ground b)", "(clear pad1)") & s


def test_footprint_follows_the_support_orientation():
    # A 10 x 2 cm bar turned 45 degrees: a block 4 cm off its centre along x lies inside the
    # bar's axis-aligned bounding square but outside the bar itself.
    bar = obj("bar", "block", (0.5, 0.0), (0.1, 0.02, 0.02), R=rot("z", np.pi / 4))
    off = on_top("b", "block", bar, size=(0.02, 0.02, 0.02), dxy=(0.04, 0.0))
    along = on_top("b", "block", bar, size=(0.02, 0.02, 0.02), dxy=(0.03, 0.03))
    contacts = [("b", "bar"), ("bar", "table")]
    assert Atom("on", "b", "bar") not in true_atoms(scene(bar, off, contacts=contacts))
    assert Atom("on", "b", "bar") in true_atoms(scene(bar, along, contacts=contacts))


def test_footprint_of_a_tilted_box_matches_brute_force():
    rng = np.random.default_rng(3)
    for _ in range(20):
        R = rot("x", rng.uniform(-1.5, 1.5)) @ rot("y", rng.uniform(-1.5, 1.5)) @ rot("z", rng.uniform(0, 6))
        box = obj("box", "block", (0.0, 0.0), rng.uniform(0.02, 0.1, 3), z=0.2, R=R)
        points = [obj(f"p{k}", "block", rng.uniform(-0.08, 0.08, 2), (0.01,) * 3) for k in range(30)]
        g = scene_geometry(scene(box, *points, contacts=[]))
        over = g.over(0.0)
        i_box = g.names.index("box")
        zs = np.linspace(-0.2, 0.6, 8001)
        for p in points:
            i = g.names.index(p.name)
            line = np.stack([np.full_like(zs, p.position[0]), np.full_like(zs, p.position[1]), zs], 1)
            local = (line - box.position) @ R
            brute = bool(np.any(np.all(np.abs(local) <= box.half_extents, axis=1)))
            assert over[i, i_box] == brute, (p.position, R)


# ----------------------------------------------------------------------------------------------
# Left, right, front, behind


def test_nearly_aligned_objects_are_neither_left_nor_right():
    a = obj("a", "block", (0.5, 0.0))
    for dy, expect in ((0.02, set()), (-0.029, set()), (0.04, {"(left a b)"}), (-0.04, {"(left b a)"})):
        b = obj("b", "block", (0.62, dy))
        s = true_atoms(scene(a, b))
        assert of("left", s) == expect, dy
        assert of("right", s) == {f"(right {x} {y})" for x, y in (e[6:-1].split()[::-1] for e in expect)}
        assert of("behind", s) == {"(behind a b)"} and of("front", s) == {"(front b a)"}


def test_directions_follow_the_front_camera_viewer_and_can_take_the_robots_view():
    near = obj("near", "block", (0.4, 0.1))    # nearer the robot, on the robot's left (+y)
    far = obj("far", "block", (0.7, -0.1))
    snap = scene(near, far)
    camera = true_atoms(snap)
    assert atoms("(front far near)", "(behind near far)", "(left far near)", "(right near far)") <= camera
    robot = true_atoms(snap, PredicateConfig(viewer_direction=(-2.0, 0.0)))
    assert atoms("(front near far)", "(behind far near)", "(left near far)", "(right far near)") <= robot


def test_stacked_and_held_objects_have_directions_except_along_the_vertical():
    a = obj("a", "block", (0.5, 0.0))
    b = on_top("b", "block", a, dxy=(0.0, 0.02))
    c = obj("c", "block", (0.5, 0.2))
    h = obj("h", "block", (0.5, -0.2), z=0.3)
    s = true_atoms(scene(a, b, c, h, held=["h"], contacts=[("a", "b"), ("a", "table"), ("c", "table"),
                                                          ("h", "gripper")]))
    assert atoms("(left a c)", "(left b c)", "(left h a)", "(left h b)", "(left h c)") <= s
    assert not {Atom(p, "a", "b") for p in SPATIAL} & s and not {Atom(p, "b", "a") for p in SPATIAL} & s


# ----------------------------------------------------------------------------------------------
# Containers, the gripper, articulations


def test_block_inside_the_bowl():
    bowl = obj("bowl1", "bowl", (0.5, 0.0), (0.16, 0.16, 0.06))
    b = obj("b", "block", (0.52, 0.01), z=0.005 + 0.025)   # resting on the bowl's floor
    s = true_atoms(scene(bowl, b))
    assert atoms("(in b bowl1)", "(ground bowl1)", "(clear bowl1)", "(clear b)") <= s
    assert not atoms("(on b bowl1)", "(above b bowl1)", "(ground b)", "(empty bowl1)") & s
    assert not {a for a in s if a.predicate in SPATIAL and "bowl1" in a.args and "b" in a.args}
    assert Atom("empty", "bowl1") in true_atoms(scene(bowl))
    # carried over a block on the table: the block is under the bowl, not in it
    carried = moved(bowl, dz=0.1)
    s = true_atoms(scene(carried, obj("b", "block", (0.5, 0.0)), held=["bowl1"], contacts=[("b", "table")]))
    assert atoms("(above bowl1 b)", "(empty bowl1)", "(ground b)") <= s and Atom("in", "b", "bowl1") not in s
    # the same box that is no container holds nothing
    crate = dataclasses.replace(bowl, kind="block", container=False)
    assert Atom("in", "b", "bowl1") not in true_atoms(scene(crate, b))


def test_resting_on_the_rim_is_on_reaching_below_it_is_in():
    bowl = obj("bowl1", "bowl", (0.5, 0.0), (0.06, 0.06, 0.02))
    big = on_top("b", "block", bowl, size=(0.08, 0.08, 0.08))
    s = true_atoms(scene(bowl, big))
    assert Atom("in", "b", "bowl1") not in s and Atom("on", "b", "bowl1") in s
    assert Atom("empty", "bowl1") in s and Atom("clear", "bowl1") not in s
    # a bottle standing in a short cup: its centre is above the rim, yet it is in the cup
    cup = obj("cup1", "cup", (0.5, 0.0), (0.08, 0.08, 0.06))
    bottle = obj("bottle1", "bottle", (0.5, 0.0), (0.04, 0.04, 0.14), z=0.004 + 0.07)
    s = true_atoms(scene(cup, bottle))
    assert atoms("(in bottle1 cup1)", "(clear cup1)") <= s
    assert not atoms("(on bottle1 cup1)", "(ground bottle1)", "(empty cup1)", "(above bottle1 cup1)") & s
    # beside the cup, with its centre outside the cup's footprint grown by in_margin
    beside = obj("bottle1", "bottle", (0.5, 0.051), (0.02, 0.02, 0.14))
    assert atoms("(ground bottle1)", "(empty cup1)") <= true_atoms(scene(cup, beside))


def test_thin_objects_stack_one_way_only():
    low = obj("pad1", "pad", (0.5, 0.0), (0.1, 0.1, 0.004))
    high = on_top("pad2", "pad", low, (0.1, 0.1, 0.004))
    s = true_atoms(scene(low, high))
    assert atoms("(on pad2 pad1)", "(above pad2 pad1)", "(ground pad1)") <= s
    assert not atoms("(on pad1 pad2)", "(above pad1 pad2)", "(ground pad2)") & s


def test_a_wide_object_is_above_a_small_one_under_its_edge():
    block = obj("b", "block", (0.5, 0.0), (0.03, 0.03, 0.03))
    tray = obj("tray", "block", (0.5, 0.1), (0.3, 0.3, 0.01), z=0.2)
    s = true_atoms(scene(block, tray, held=["tray"], contacts=[("b", "table"), ("tray", "gripper")]))
    assert Atom("above", "tray", "b") in s and Atom("above", "b", "tray") not in s
    far = moved(tray, dy=0.17)
    assert Atom("above", "tray", "b") not in true_atoms(scene(block, far, contacts=[]))


def test_bottle_lying_in_the_rack():
    rack = obj("rack1", "rack", (0.5, 0.0), (0.3, 0.12, 0.1))
    bottle = obj("bottle1", "bottle", (0.5, 0.0), (0.07, 0.07, 0.28), z=0.06, R=rot("y", np.pi / 2))
    s = true_atoms(scene(rack, bottle))
    assert atoms("(in bottle1 rack1)", "(ground rack1)", "(clear bottle1)") <= s
    assert not atoms("(ground bottle1)", "(empty rack1)", "(on bottle1 rack1)") & s


def test_block_held_in_the_gripper():
    a = obj("a", "block", (0.5, 0.0))
    b = on_top("b", "block", a)                                # just grasped, still touching a
    target = obj("target", "marker", (0.5, 0.0), (0.04, 0.04, 0.002), z=0.25)
    held = scene(a, b, target, held=["b"], contacts=[("a", "b"), ("b", "gripper"), ("a", "table")])
    s = true_atoms(held)
    assert atoms("(holding b)", "(clear a)", "(ground a)", "(above b a)", "(clear target)") <= s
    assert not atoms("(free)", "(ground b)", "(clear b)", "(on b a)", "(ground target)") & s
    lifted = moved(b, dz=0.25)
    s = true_atoms(scene(a, lifted, target, held=["b"], contacts=[("b", "gripper"), ("a", "table")]))
    assert atoms("(holding b)", "(above b target)", "(above b a)") <= s


def test_cup_with_and_without_particles():
    full = obj("cup1", "cup", (0.5, 0.1), (0.06, 0.06, 0.09), particles=12)
    dry = obj("cup2", "cup", (0.5, -0.1), (0.06, 0.06, 0.09))
    block = obj("b", "block", (0.7, 0.0))
    s = true_atoms(scene(full, dry, block))
    assert of("empty", s) == {"(empty cup2)"}
    poured = true_atoms(scene(dataclasses.replace(full, particles=0), dataclasses.replace(dry, particles=3),
                              block))
    assert of("empty", poured) == {"(empty cup1)"}


@pytest.mark.parametrize("kind,size", [("drawer", (0.3, 0.3, 0.2)), ("tap", (0.05, 0.05, 0.2)),
                                       ("button", (0.05, 0.05, 0.02))])
def test_articulations_open_from_the_threshold(kind, size):
    for joint, expect in ((0.0, False), (0.49, False), (0.5, True), (1.0, True)):
        s = true_atoms(scene(obj("x1", kind, (0.5, 0.0), size, joint=joint), obj("b", "block", (0.5, 0.4))))
        assert (Atom("open", "x1") in s) == expect, joint
        assert Atom("open", "b") not in s
    assert Atom("open", "x1") in true_atoms(scene(obj("x1", kind, (0.5, 0.0), size, joint=0.3)),
                                            PredicateConfig(open_threshold=0.25))


def test_jar_with_and_without_its_lid():
    jar = obj("jar1", "jar", (0.5, 0.0), (0.08, 0.08, 0.12))
    lid = on_top("lid1", "lid", jar, size=(0.085, 0.085, 0.02))
    s = true_atoms(scene(jar, lid))
    assert atoms("(on lid1 jar1)", "(above lid1 jar1)", "(clear lid1)", "(ground jar1)", "(empty jar1)") <= s
    assert not atoms("(open jar1)", "(clear jar1)") & s
    apart = obj("lid1", "lid", (0.6, 0.0), (0.085, 0.085, 0.02))
    assert atoms("(open jar1)", "(clear jar1)", "(ground lid1)") <= true_atoms(scene(jar, apart))
    inside = obj("lid1", "lid", (0.5, 0.0), (0.05, 0.05, 0.02), z=0.03)
    s = true_atoms(scene(jar, inside))
    assert Atom("in", "lid1", "jar1") in s and Atom("open", "jar1") not in s
    screwed = moved(lid, dz=-0.008)   # 8 mm down over the rim
    s = true_atoms(scene(jar, screwed))
    assert Atom("on", "lid1", "jar1") in s and Atom("in", "lid1", "jar1") not in s
    sunk = moved(lid, dz=-0.015)      # deeper: reaches into the jar
    s = true_atoms(scene(jar, sunk))
    assert Atom("in", "lid1", "jar1") in s and not atoms("(on lid1 jar1)", "(open jar1)") & s
    cover = on_top("b", "block", jar)          # a block on the jar is not its lid
    assert Atom("open", "jar1") in true_atoms(scene(jar, cover))


def test_floating_marker_is_not_on_the_ground():
    m = obj("target", "marker", (0.5, 0.0), (0.04, 0.04, 0.002), z=0.2)
    s = true_atoms(scene(m, contacts=[]))
    assert s == atoms("(free)", "(clear target)")


def test_empty_scene_and_table_height():
    assert true_atoms(scene()) == {Atom("free")}
    raised = obj("a", "block", (0.5, 0.0), z=0.75 + 0.025)
    assert Atom("ground", "a") in true_atoms(scene(raised, contacts=[], table_height=0.75))
    assert Atom("ground", "a") not in true_atoms(scene(raised, contacts=[], table_height=0.7))
    assert Atom("ground", "a") in true_atoms(scene(raised, contacts=[("a", "table")], table_height=0.7))


# ----------------------------------------------------------------------------------------------
# Consistency over random snapshots


def random_snapshot(rng: np.random.Generator) -> WorldSnapshot:
    kinds = ["block", "block", "cup", "bowl", "lid", "jar", "pad", "drawer", "button", "tap", "marker",
             "meat", "grill"]
    objs: list[ObjectState] = []
    contacts: set[tuple[str, str]] = set()
    for k in range(int(rng.integers(2, 8))):
        kind = kinds[rng.integers(len(kinds))]
        name = f"{kind}{k}"
        size = rng.uniform(0.02, 0.12, 3)
        joint = float(rng.uniform()) if kind in {"drawer", "button", "tap"} else None
        particles = int(rng.integers(0, 3)) * (kind in CONTAINERS)
        R = rot("z", rng.uniform(0, 2 * np.pi))
        if rng.uniform() < 0.15:
            R = R @ rot("x", rng.uniform(-0.4, 0.4))
        choice = rng.uniform()
        if objs and choice < 0.35:              # stacked on an earlier object
            base = objs[rng.integers(len(objs))]
            o = on_top(name, kind, base, size, dxy=rng.uniform(-0.04, 0.04, 2), joint=joint,
                       particles=particles)
            contacts.add((name, base.name))
        elif objs and choice < 0.5:             # dropped into (or onto) an earlier object
            base = objs[rng.integers(len(objs))]
            o = obj(name, kind, base.position[:2] + rng.uniform(-0.02, 0.02, 2), size * 0.5,
                    z=base.position[2], joint=joint, particles=particles)
            contacts.add((name, base.name))
        else:                                    # on the table or in the air
            z = size[2] / 2 + (0.0 if rng.uniform() < 0.8 else rng.uniform(0.05, 0.3))
            o = obj(name, kind, rng.uniform((0.3, -0.3), (0.7, 0.3)), size, z=z, joint=joint,
                    particles=particles)
            if z == size[2] / 2:
                contacts.add((name, "table"))
        o = dataclasses.replace(o, pose=np.block([[R @ o.pose[:3, :3], o.pose[:3, 3:]], [np.eye(4)[3:]]]))
        objs.append(o)
    movable = [o.name for o in objs if o.kind in {"block", "cup", "lid", "meat"}]
    held = [movable[rng.integers(len(movable))]] if movable and rng.uniform() < 0.3 else []
    return scene(*objs, held=held, contacts=contacts | {(h, "gripper") for h in held})


def test_consistency_over_random_snapshots():
    rng = np.random.default_rng(2024)
    seen = dict.fromkeys(RULES, 0)
    for _ in range(300):
        snap = random_snapshot(rng)
        names, t = truth_arrays(snap)
        s = true_atoms(snap)
        for p in seen:
            seen[p] += int(np.sum(t[p]))
        assert {str(a) for a in s} == {str(a) for a in _atoms_from(names, t)}
        assert np.array_equal(t["left"], t["right"].T) and np.array_equal(t["front"], t["behind"].T)
        assert not np.any(t["left"] & t["right"]) and not np.any(t["front"] & t["behind"])
        for a in s:
            if a.predicate == "left":
                assert Atom("right", a.args[1], a.args[0]) in s
            if a.predicate == "front":
                assert Atom("behind", a.args[1], a.args[0]) in s
            if a.predicate == "on":
                assert Atom("above", *a.args) in s and Atom("in", *a.args) not in s
                assert Atom("clear", a.args[1]) not in s and Atom("ground", a.args[0]) not in s
            if a.predicate == "above":
                assert Atom("above", a.args[1], a.args[0]) not in s
                assert not {Atom(p, *a.args) for p in SPATIAL} & s
            if a.predicate == "in":
                assert snap.objects[a.args[1]].container and Atom("empty", a.args[1]) not in s
            if a.predicate == "holding":
                x = a.args[0]
                assert not atoms("(free)") & s and not {Atom("ground", x), Atom("clear", x)} & s
                assert not any(b.predicate in {"on", "in"} and b.args[0] == x for b in s)
            if a.predicate == "empty":
                assert snap.objects[a.args[0]].container and snap.objects[a.args[0]].particles == 0
            if a.predicate == "open":
                assert snap.objects[a.args[0]].joint is not None or snap.objects[a.args[0]].kind == "jar"
        assert (Atom("free") in s) == (not snap.held)
        truth = state_vector(snap)
        candidates = all_ground_atoms(objects_of(snap))
        assert set(np.array(candidates, dtype=object)[truth]) == set(s)
    assert all(v > 0 for v in seen.values()), seen  # every predicate was exercised


def _atoms_from(names, t):
    for p, v in t.items():
        for idx in zip(*np.nonzero(np.atleast_1d(v))):
            yield Atom(p, *([] if v.ndim == 0 else [names[i] for i in idx]))


# ----------------------------------------------------------------------------------------------
# Candidate atoms, the domain, bad input


def test_candidate_atoms_are_complete_sorted_and_deterministic():
    objects = {"cup1": "cup", "block2": "block", "block1": "block", "tap1": "tap"}
    one = all_ground_atoms(objects)
    assert one == all_ground_atoms(list(reversed(list(objects.items()))))
    assert one == sorted(one) and len(set(one)) == len(one)
    n = len(objects)
    arity = domain_vocabulary()[0]
    assert len(one) == sum(1 if a == 0 else n if a == 1 else n * (n - 1) for a in arity.values())
    assert len(one) == 1 + 5 * n + 7 * n * (n - 1)
    assert Atom("on", "block1", "block2") in one and Atom("on", "block1", "block1") not in one
    assert [str(a) for a in one[:3]] == ["(above block1 block2)", "(above block1 cup1)",
                                         "(above block1 tap1)"]
    with pytest.raises(ValueError, match="'jar9'.*unknown kind 'vase'"):
        all_ground_atoms({"jar9": "vase"})
    with pytest.raises(ValueError, match="'a'.*more than once"):
        all_ground_atoms([("a", "block"), ("a", "cup")])


def test_rules_are_the_domains_predicates_with_its_arities():
    domain = load_domain("tabletop")
    assert set(RULES) == set(domain.predicates)
    snap = scene(obj("a", "block", (0.5, 0.0)), obj("b", "cup", (0.5, 0.2)))
    _, t = truth_arrays(snap)
    for pred, params in domain.predicates.items():
        assert t[pred].shape == (2,) * len(params) and t[pred].dtype == bool, pred
    kinds = domain_vocabulary()[1]
    assert {"block", "tap", "drawer", "marker"} <= kinds and not {"movable", "fixture", "handled"} & kinds


def _bad(**change) -> WorldSnapshot:
    a = obj("block1", "block", (0.5, 0.0))
    return scene(dataclasses.replace(a, **change), obj("b", "block", (0.5, 0.2)), contacts=[])


@pytest.mark.parametrize("change,message", [
    (dict(kind="vase"), "'block1'.*unknown kind 'vase'"),
    (dict(pose=np.eye(3)), "'block1'.*pose must be a finite 4x4"),
    (dict(pose=np.full((4, 4), np.nan)), "'block1'.*pose must be a finite 4x4"),
    (dict(pose="identity"), "'block1'.*pose must be a finite 4x4"),
    (dict(pose=np.diag([1.0, 2.0, 1.0, 1.0])), "'block1'.*rigid transform"),
    (dict(pose=np.diag([1.0, 1.0, -1.0, 1.0])), "'block1'.*rigid transform"),
    (dict(half_extents=np.array([0.1, 0.0, 0.1])), "'block1'.*half_extents"),
    (dict(half_extents=np.array([0.1, 0.1])), "'block1'.*half_extents"),
    (dict(joint=0.5), "'block1'.*has no joint"),
    (dict(particles=2), "'block1'.*not a container"),
    (dict(particles=-1, container=True), "'block1'.*particles"),
])
def test_bad_object_gives_an_error_naming_it(change, message):
    with pytest.raises(ValueError, match=message):
        true_atoms(_bad(**change))


def test_bad_snapshot_gives_clear_errors():
    a = obj("block1", "block", (0.5, 0.0))
    with pytest.raises(ValueError, match="'drawer1'.*needs a joint"):
        true_atoms(scene(dataclasses.replace(obj("drawer1", "drawer", (0.5, 0.0)), joint=None)))
    with pytest.raises(ValueError, match="'drawer1'.*needs a joint"):
        true_atoms(scene(obj("drawer1", "drawer", (0.5, 0.0), joint=1.5)))
    with pytest.raises(ValueError, match="held object 'ghost'"):
        true_atoms(scene(a, held=["ghost"]))
    with pytest.raises(ValueError, match="contact.*ghost"):
        true_atoms(scene(a, contacts=[("block1", "ghost")]))
    with pytest.raises(ValueError, match="'Block1'.*lowercase"):
        true_atoms(scene(dataclasses.replace(a, name="Block1")))
    with pytest.raises(ValueError, match="'table'.*lowercase PDDL name.*other than"):
        true_atoms(scene(dataclasses.replace(a, name="table")))
    with pytest.raises(ValueError, match="'block1' is stored under the key 'x'"):
        true_atoms(WorldSnapshot({"x": a}))
    with pytest.raises(TypeError, match="WorldSnapshot"):
        true_atoms({"block1": a})


@pytest.mark.parametrize("change,message", [
    (dict(on_height_tol=-0.01), "on_height_tol"),
    (dict(above_height_tol=0.005), "above_height_tol must be >= on_height_tol"),
    (dict(on_margin=0.02), "above_margin must be >= on_margin"),
    (dict(open_threshold=1.0), "open_threshold"),
    (dict(direction_margin=float("nan")), "direction_margin"),
    (dict(viewer_direction=(0.0, 0.0)), "viewer_direction"),
])
def test_bad_config_is_refused(change, message):
    with pytest.raises(ValueError, match=message):
        PredicateConfig(**change)


# ----------------------------------------------------------------------------------------------
# Scenes matching the task problems: their init atoms come out (spatial ones as laid out)


def _row(names_kinds_sizes, x=0.55, y0=-0.2, dy=0.15):
    return [obj(n, k, (x, y0 + i * dy), s) for i, (n, k, s) in enumerate(names_kinds_sizes)]


CUP, JAR, BTN = (0.06, 0.06, 0.09), (0.08, 0.08, 0.12), (0.05, 0.05, 0.02)


def _stack_blocks():
    b1, b2, b3 = _row([("block1", "block", BLOCK), ("block2", "block", BLOCK), ("block3", "block", BLOCK)])
    return scene(b1, b2, b3, obj("block4", "block", (0.7, b1.position[1])))


def _compose_stack_five():
    b1, b3 = obj("block1", "block", (0.5, -0.1)), obj("block3", "block", (0.5, 0.1))
    b2 = on_top("block2", "block", b1)
    b4 = on_top("block4", "block", b3)
    return scene(b1, b2, b3, b4, on_top("block5", "block", b4))


def _meat_off_grill():
    grill = obj("grill1", "grill", (0.5, 0.0), (0.3, 0.2, 0.08))
    return scene(grill, on_top("steak", "meat", grill, (0.08, 0.06, 0.02), dxy=(0, -0.07)),
                 on_top("chicken", "meat", grill, (0.08, 0.06, 0.02), dxy=(0, 0.07)))


def _compose_kitchen():
    grill = obj("grill1", "grill", (0.35, -0.3), (0.2, 0.2, 0.08))
    jar = obj("jar1", "jar", (0.35, 0.0), JAR)
    pad = obj("pad1", "pad", (0.35, 0.3), (0.1, 0.1, 0.004))
    return scene(grill, on_top("steak", "meat", grill, (0.08, 0.06, 0.02)), jar, pad,
                 obj("lid1", "lid", (0.5, 0.0), (0.085, 0.085, 0.02)),
                 obj("tap1", "tap", (0.5, -0.3), (0.05, 0.05, 0.2)),
                 obj("drawer1", "drawer", (0.75, -0.3), (0.3, 0.3, 0.2)), obj("block1", "block", (0.5, 0.3)),
                 obj("block2", "block", (0.65, 0.3)), obj("button1", "button", (0.65, 0.05), BTN))


TASK_SCENES = {
    "stack_blocks": _stack_blocks,
    "compose_stack_five": _compose_stack_five,
    "meat_off_grill": _meat_off_grill,
    "compose_kitchen": _compose_kitchen,
    "pour_from_cup_to_cup": lambda: scene(obj("cup1", "cup", (0.5, -0.1), CUP, particles=20),
                                          obj("cup2", "cup", (0.5, 0.1), CUP)),
    "compose_pour_then_place": lambda: scene(obj("cup1", "cup", (0.5, -0.1), CUP, particles=20),
                                             obj("cup2", "cup", (0.5, 0.1), CUP),
                                             obj("target", "pad", (0.35, 0.25), (0.1, 0.1, 0.004))),
    "close_jar": lambda: scene(obj("jar1", "jar", (0.5, -0.1), JAR), obj("jar2", "jar", (0.5, 0.1), JAR),
                               obj("lid1", "lid", (0.65, -0.1), (0.085, 0.085, 0.02))),
    "push_buttons": lambda: scene(*_row([(f"button{i}", "button", BTN) for i in (1, 2, 3)])),
    "open_drawer": lambda: scene(*_row([("block1", "block", BLOCK), ("drawer1", "drawer", (0.3, 0.3, 0.2))],
                                       dy=0.3)),
    "turn_tap": lambda: scene(*_row([("block1", "block", BLOCK), ("tap1", "tap", (0.05, 0.05, 0.2))])),
    "stack_wine": lambda: scene(*_row([("bottle1", "bottle", (0.07, 0.07, 0.28)),
                                       ("rack1", "rack", (0.3, 0.12, 0.1))], dy=0.3)),
    "sweep_to_dustpan": lambda: scene(obj("debris1", "debris", (0.5, -0.1), (0.02, 0.02, 0.01)),
                                      obj("dustpan1", "dustpan", (0.5, 0.15), (0.15, 0.2, 0.05)),
                                      obj("broom1", "broom", (0.65, -0.1), (0.1, 0.4, 0.03))),
    "slide_block_to_target": lambda: scene(obj("block1", "block", (0.65, 0.0)),
                                           obj("target", "pad", (0.45, 0.0), (0.1, 0.1, 0.004))),
    "pick_and_lift": lambda: scene(*_row([(f"block{i}", "block", BLOCK) for i in (1, 2, 3)]),
                                   obj("target", "marker", (0.4, -0.2), (0.04, 0.04, 0.002), z=0.3)),
    "compose_bowl_then_button": lambda: scene(obj("block1", "block", (0.5, -0.2)),
                                              obj("bowl1", "bowl", (0.5, 0.0), (0.16, 0.16, 0.06)),
                                              obj("block2", "block", (0.5, 0.2)),
                                              obj("button1", "button", (0.3, 0.0), BTN)),
}
# atoms the scene makes true that the hand-written init leaves out (none: the files are complete)
NOT_IN_INIT: dict[str, set[str]] = {}


@pytest.mark.parametrize("task", sorted(TASK_SCENES))
def test_task_scene_gives_the_problems_init(task):
    domain = load_domain("tabletop")
    problem = parse_problem(PROBLEMS / f"{task}.pddl", domain)
    snap = TASK_SCENES[task]()
    assert objects_of(snap) == problem.objects
    init = {Atom(a[0], *a[1:]) for a in problem.init}
    s = true_atoms(snap)
    assert init <= s, sorted(map(str, init - s))
    extra = {str(a) for a in s - init if a.predicate not in SPATIAL}
    assert extra == NOT_IN_INIT.get(task, set())


def test_all_task_problems_have_a_scene():
    assert {p.stem for p in PROBLEMS.glob("*.pddl")} == set(TASK_SCENES)


# ----------------------------------------------------------------------------------------------


def test_benchmark_six_object_scene(benchmark):
    """`pytest tests/sim/test_predicates.py --benchmark-enable -k benchmark` reports the time."""
    snap = _compose_stack_five()
    snap = WorldSnapshot({**snap.objects, "cup1": obj("cup1", "cup", (0.3, 0.0), CUP, particles=4)},
                         snap.contacts, snap.held)
    result = benchmark(true_atoms, snap)
    assert Atom("on", "block5", "block4") in result and len(snap.objects) == 6

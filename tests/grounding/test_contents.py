"""grounding.contents: a cup's floor read where the cameras see it, and left unread where they do not."""
import numpy as np
import pytest

from grounding.contents import ContentsConfig, read_contents

GREEN, YELLOW, TABLE = (20, 200, 30), (240, 240, 80), (230, 200, 160)


def reference(colour=GREEN) -> np.ndarray:
    ref = np.full((32, 32, 3), 128, np.uint8)
    ref[8:24, 8:24] = colour
    return ref


def grid(lo, hi, step=0.003):
    xs = np.arange(lo, hi + 1e-9, step)
    return np.stack(np.meshgrid(xs, xs, indexing="ij"), -1).reshape(-1, 2)


def cup_points(particles=0, floor_seen=True, lift=0.0, cup=GREEN, particle=YELLOW, seed=0):
    """A 6.5-cm square cup (8-mm walls, 9 cm tall, its floor 4.1 cm up) on a table at z = 0, seen from
    above (`floor_seen`) or only from the side (its outer walls and rim), with `particles` 7-mm spheres."""
    rng = np.random.default_rng(seed)
    pts, cols = [], []
    table = grid(-0.15, 0.15, 0.005)
    table = table[(np.abs(table) > 0.034).any(1)]
    pts.append(np.c_[table, np.zeros(len(table))]), cols.append(np.tile(TABLE, (len(table), 1)))
    rim = grid(-0.0325, 0.0325)
    rim = rim[(np.abs(rim) > 0.0245).any(1)]
    pts.append(np.c_[rim, np.full(len(rim), 0.09)]), cols.append(np.tile(cup, (len(rim), 1)))
    zs = np.arange(0.005, 0.09, 0.004)
    side = np.array([(x, -0.0325, z) for x in np.arange(-0.0325, 0.0326, 0.003) for z in zs])
    pts.append(side), cols.append(np.tile(cup, (len(side), 1)))
    if floor_seen:
        floor = grid(-0.0245, 0.0245)
        fz = np.full(len(floor), 0.041)
        fc = np.tile(cup, (len(floor), 1))
        for _ in range(particles):
            c = rng.uniform(-0.015, 0.015, 2)
            hit = np.linalg.norm(floor - c, axis=1) < 0.006
            fz[hit] = 0.041 + 0.012
            fc[hit] = particle
        pts.append(np.c_[floor, fz]), cols.append(fc)
    p = np.concatenate(pts).astype(np.float32)
    on_cup = np.abs(p[:, :2]).max(1) <= 0.0326
    p[on_cup & (p[:, 2] > 0), 2] += lift
    return p, np.concatenate(cols).astype(np.uint8)


CENTRE = np.array([0.0, 0.0, 0.045])


def test_a_floor_seen_from_above_reads_empty_or_full():
    empty = read_contents(*cup_points(0), reference(), CENTRE, 0.0)
    assert empty.verdict == "empty" and empty.coverage > 0.9 and empty.foreign == 0
    full = read_contents(*cup_points(3), reference(), CENTRE, 0.0)
    assert full.verdict == "full" and full.foreign >= ContentsConfig().full_at


def test_contents_of_the_cups_own_colour_are_seen_by_their_height():
    full = read_contents(*cup_points(3, particle=GREEN), reference(), CENTRE, 0.0)
    assert full.verdict == "full"


@pytest.mark.parametrize("kind", ["side view only", "held up", "no such colour"])
def test_an_unseen_floor_is_not_read(kind):
    if kind == "side view only":
        points = cup_points(3, floor_seen=False)
    elif kind == "held up":
        points = cup_points(3, lift=0.1)
    else:
        points = cup_points(3, cup=(200, 30, 200))
    assert read_contents(*points, reference(), CENTRE, 0.0).verdict is None


def test_the_config_refuses_nonsense():
    with pytest.raises(ValueError):
        ContentsConfig(empty_at=4, full_at=4)
    with pytest.raises(ValueError):
        ContentsConfig(coverage=0.0)


def test_the_pour_scenes_cups_read_from_the_wrist_camera_above_and_not_from_the_scene():
    """Rendered: the pour task's full and empty cup, each seen by the wrist camera 30 cm above it (an
    inspection's pose), read right; from the home pose no camera sees either floor well enough to say empty."""
    from integration.inspection import Inspector
    from sim.cameras import CameraConfig, scene_points
    from sim.predicates import true_atoms
    from sim.references import canonical_views
    from sim.tasks import get_task, settled_world
    from grounding.refine import table_height
    from planner import Atom
    scene = get_task("pour_from_cup_to_cup").scene(5)
    world = settled_world(scene, cameras=CameraConfig())
    refs = dict(canonical_views(scene, seed=5))
    with world.privileged("scorer"):
        truth = true_atoms(world.snapshot())
        at = {o.name: world.object_pose(o.name).translation() for o in scene.objects if o.kind == "cup"}

    def read(name):
        cams = list(world.observe().cameras.values())
        p, c = scene_points([x.rgb for x in cams], [x.depth for x in cams], [x.K for x in cams], [x.X_WC for x in cams])
        return read_contents(p, c, refs[name], at[name], table_height(p)).verdict

    assert all(read(n) != "empty" or Atom("empty", n) in truth for n in at)
    inspector = Inspector(world)
    for name in at:
        moved, what, _ = inspector.look(at[name])
        assert moved, what
        assert read(name) == ("empty" if Atom("empty", name) in truth else "full")
        assert inspector.back()[0]

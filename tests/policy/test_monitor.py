"""The executor's effects monitor (policy.monitor): the committed grounder judging, from rendered
images alone, whether a slide did what it should."""
from pathlib import Path

import numpy as np
import pytest

from grounding.refine import SHAPE_FIELDS, Parts, RefineConfig
from planner import Action, Atom, load_domain
from grounding.refine import RISE
from policy.monitor import EffectsMonitor, add_effects, load_monitor

GROUNDER = Path(__file__).resolve().parents[2] / "grounding" / "checkpoints" / "grounder.safetensors"


def test_add_effects_are_the_schema_add_list_bound_to_the_arguments():
    domain = load_domain("tabletop")
    assert sorted(add_effects(domain, Action("slide-on", "block1", "pad1"))) == [
        Atom("above", "block1", "pad1"), Atom("on", "block1", "pad1")]
    assert Atom("holding", "cup1") in add_effects(domain, Action("pick", "cup1"))
    with pytest.raises(ValueError, match="takes 2"):
        add_effects(domain, Action("slide-on", "block1"))
    with pytest.raises(KeyError):
        add_effects(domain, Action("fly", "block1"))
    with pytest.raises(ValueError, match="threshold"):
        EffectsMonitor(object(), threshold=1.0)


class PartsGrounder:
    """A grounder that says what it refined: every atom at `p`, each object's part rising `high` (m)."""
    refine = RefineConfig()

    def __init__(self, p: float, high: dict[str, float]):
        self.p, self.high = p, high

    def ground_parts(self, observation, objects, references):
        shapes = np.full((len(objects), len(SHAPE_FIELDS)), np.nan)
        shapes[:, SHAPE_FIELDS.index("high")] = [self.high.get(n, np.nan) for n in objects]
        p = {Atom("on", "block1", "pad1"): self.p, Atom("above", "block1", "pad1"): self.p}
        return p, Parts(np.zeros((len(objects), 3)), np.full((len(objects), 2, 2), np.nan), shapes, 0.0)


def test_an_argument_that_stands_must_be_seen_standing():
    """A block whose part is flat (a pad of its colour mistaken for it) or was not found makes the verdict
    undone however likely the effects; a flat kind (the pad) is never asked to stand."""
    slide, objects = Action("slide-on", "block1", "pad1"), {"block1": "block", "pad1": "pad"}
    seen = EffectsMonitor(PartsGrounder(0.9, {"block1": 0.045, "pad1": 0.002})).judge(None, slide, objects, {})
    assert seen.unseen == () and seen.holds(0.5) and not seen.holds(0.95) and seen.rises == {"block1": 0.045}
    for high in (0.002, RISE - 1e-3, None):
        m = EffectsMonitor(PartsGrounder(0.99, {"block1": high} if high is not None else {}))
        judged = m.judge(None, slide, objects, {})
        assert judged.unseen == ("block1",) and not judged.holds(0.5)
        assert not m.holds(None, slide, objects, {}) and m.probabilities(None, slide, objects, {}) == judged.probabilities
    assert EffectsMonitor(PartsGrounder(0.99, {})).judge(None, Action("slide-on", "block1", "pad1"),
                                                          {"block1": "drawer", "pad1": "pad"}, {}).unseen == ()   # left as located


def test_a_grounder_that_does_not_say_what_it_refined_is_judged_on_its_probabilities():
    class Plain:
        def ground(self, observation, objects, references):
            return {Atom("on", "block1", "pad1"): 0.7}
    judged = EffectsMonitor(Plain()).judge(None, Action("slide-on", "block1", "pad1"), {"block1": "block", "pad1": "pad"}, {})
    assert judged == ({Atom("on", "block1", "pad1"): 0.7}, (), {}) and judged.holds(0.5)


def test_the_committed_grounder_tells_a_slide_undone_from_done():
    """Fresh scenes (seeds no split uses): before the expert's slide its effects do not hold, after it
    they do, judged on the world's own rendered cameras."""
    import torch

    from sim.expert import Expert
    from sim.generate import start_episode
    from sim.references import canonical_views
    torch.set_num_threads(1)
    monitor = load_monitor(GROUNDER)
    assert load_monitor(GROUNDER) is monitor                     # loaded once per process
    for seed in (7_100_000, 7_100_001):
        start = start_episode("slide_block_to_target", seed)
        refs = dict(canonical_views(start.scene, seed=seed))
        slide = next(a for a in start.plan if a.name == "slide-on")
        before = monitor.probabilities(start.world.observe(), slide, start.objects, refs)
        assert set(before) == set(add_effects(monitor.domain, slide))
        assert not monitor.holds(start.world.observe(), slide, start.objects, refs), before
        Expert(start.world, seed=seed, record=False).execute(start.plan)
        assert start.task.success(start.world)
        after = monitor.judge(start.world.observe(), slide, start.objects, refs)
        assert after.unseen == () and after.holds(monitor.threshold), after
        p, parts = monitor.grounder.ground_parts(start.world.observe(), start.objects, refs)
        assert p == monitor.grounder.ground(start.world.observe(), start.objects, refs)
        assert parts.shapes.shape == (len(start.objects), len(SHAPE_FIELDS))

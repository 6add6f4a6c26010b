"""The executor's effects monitor (policy.monitor): the committed grounder judging, from rendered
images alone, whether a slide did what it should."""
from pathlib import Path

import pytest

from planner import Action, Atom, load_domain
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
        assert monitor.holds(start.world.observe(), slide, start.objects, refs), \
            monitor.probabilities(start.world.observe(), slide, start.objects, refs)

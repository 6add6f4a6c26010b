"""The committed grounders (OOTAMP and PerTAMP, grounding/checkpoints/): each loads without
unpickling and grounds the first observation of fresh task scenes (seeds no split of the dataset
uses) well, from what a real robot has: rendered RGB-D, calibration, joint state, references."""
from common.seeds import UNIT_TESTS
from pathlib import Path

import pytest
import torch

CHECKPOINTS = Path(__file__).resolve().parents[2] / "grounding" / "checkpoints"
TASKS = ("stack_blocks", "open_drawer", "meat_off_grill", "stack_wine", "close_jar", "turn_tap")


@pytest.fixture(scope="module")
def scenes():
    """(objects, references, observation, true atoms, true centres) of each task's first observation."""
    from sim.generate import GenerationConfig, start_episode
    from sim.predicates import true_atoms
    from sim.references import canonical_views
    out = []
    for i, task in enumerate(TASKS):
        start = start_episode(task, UNIT_TESTS + i, GenerationConfig())
        refs = dict(canonical_views(start.scene))
        snap = start.world.snapshot()
        centres = {n: snap.objects[n].position for n in start.objects}
        out.append((start.objects, refs, start.world.observe(), true_atoms(snap), centres))
    return out


@pytest.mark.parametrize("name", ["ootamp", "pertamp"])
def test_each_committed_grounder_grounds_fresh_task_scenes(name, scenes):
    from grounding.grounder import load_grounder
    path = CHECKPOINTS / f"{name}.safetensors"
    assert path.is_file(), f"{path}: the committed {name} grounder (python -m grounding.train.make_default --model {name} ...)"
    assert path.stat().st_size <= 20 * 2 ** 20
    grounder = load_grounder(path)
    assert grounder.model.config.__class__.__name__.lower().startswith(name)
    torch.set_num_threads(1)
    tp = fp = fn = right = total = 0
    for objects, refs, obs, truth, _ in scenes:
        p = grounder.ground(obs, objects, refs)
        for atom, prob in p.items():
            said, true = prob > 0.5, atom in truth
            tp += said and true
            fp += said and not true
            fn += true and not said
            right += said == true
            total += 1
    f1 = 2 * tp / (2 * tp + fp + fn)
    assert right / total > 0.95 and f1 > 0.8, (name, right / total, f1)


def test_the_default_grounder_revises_its_atoms_with_its_parts_head(scenes):
    """grounder.safetensors has its parts head beside it (fitted to it: grounder.head.json), which
    load_grounder takes by default, with the refinement it was fitted on; before the rules it changes
    the head's predicates, never the others, and grounds fresh scenes as well."""
    from grounding import parts_head
    from grounding.grounder import load_grounder
    path = CHECKPOINTS / "grounder.safetensors"
    assert parts_head.head_path(path).is_file(), "python -m grounding.train.fit_head grounding/checkpoints/grounder.safetensors ..."
    with_head, without = load_grounder(path), load_grounder(path, head=None)
    assert with_head.head is not None and without.head is None and with_head.refine == with_head.head.refine
    raw_head, raw = load_grounder(path, rules=()), load_grounder(path, rules=(), head=None, refine=with_head.refine)
    own = set(with_head.head.config.predicates)
    torch.set_num_threads(1)
    right = total = changed = 0
    for objects, refs, obs, truth, _ in scenes:
        p, q = with_head.ground(obs, objects, refs), without.ground(obs, objects, refs)
        assert p.keys() == q.keys()
        for atom, prob in p.items():
            right += (prob > 0.5) == (atom in truth)
            total += 1
            changed += abs(prob - q[atom]) > 1e-6
        a, b = raw_head.ground(obs, objects, refs), raw.ground(obs, objects, refs)
        assert all(a[atom] == b[atom] for atom in a if atom.name not in own)
    assert changed and right / total > 0.97, (changed, right / total)


def test_refinement_brings_the_committed_grounders_centres_to_the_objects(scenes):
    """The located centres, refined from the rendered 128-px depth and colour (grounding.refine), lie
    nearer the true centres (read here only to score) than the model's own."""
    import numpy as np
    from grounding.grounder import load_grounder
    from grounding.atoms import atom_rows
    from grounding.inputs import from_observation
    from sim.predicates import all_ground_atoms
    grounder = load_grounder(CHECKPOINTS / "grounder.safetensors")
    c = grounder.model.config
    located_err, refined_err = [], []
    for objects, refs, obs, _, centres in scenes:
        names = list(objects)
        scene = from_observation(obs, names, refs, c.size, c.cameras)
        with torch.no_grad():
            _, located = grounder.model(scene, atom_rows(all_ground_atoms(objects), names, c.converse)[None])
        located = located[0, :len(names)].numpy().astype(float)
        refined, extents, shapes, _ = grounder.refined(obs, names, refs, located, [objects[n] for n in names])
        true = np.array([centres[n] for n in names])
        located_err += list(np.abs(located - true)[:, :2].ravel())
        refined_err += list(np.abs(refined - true)[:, :2].ravel())
        inside = ~np.isnan(extents[:, 0, 0])
        assert ((extents[inside, 0] <= refined[inside, :2] + 1e-9) & (refined[inside, :2] <= extents[inside, 1] + 1e-9)).all()
    assert np.median(refined_err) < 0.003 and np.median(refined_err) < 0.5 * np.median(located_err), \
        (np.median(located_err), np.median(refined_err))

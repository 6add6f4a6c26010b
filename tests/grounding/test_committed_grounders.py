"""The committed grounders (OOTAMP and PerTAMP, grounding/checkpoints/): each loads without
unpickling and grounds the first observation of fresh task scenes (seeds no split of the dataset
uses) well, from what a real robot has: rendered RGB-D, calibration, joint state, references."""
from pathlib import Path

import pytest
import torch

CHECKPOINTS = Path(__file__).resolve().parents[2] / "grounding" / "checkpoints"
TASKS = ("stack_blocks", "open_drawer", "meat_off_grill", "stack_wine", "close_jar", "turn_tap")


@pytest.fixture(scope="module")
def scenes():
    """(objects, references, observation, true atoms) of each task's first observation."""
    from sim.generate import GenerationConfig, start_episode
    from sim.predicates import true_atoms
    from sim.references import canonical_views
    out = []
    for i, task in enumerate(TASKS):
        start = start_episode(task, 7_000_000 + i, GenerationConfig())
        refs = dict(canonical_views(start.scene))
        out.append((start.objects, refs, start.world.observe(), true_atoms(start.world.snapshot())))
    return out


@pytest.mark.parametrize("name", ["ootamp", "pertamp"])
def test_each_committed_grounder_grounds_fresh_task_scenes(name, scenes):
    from grounding.grounder import load_grounder
    path = CHECKPOINTS / f"{name}.safetensors"
    assert path.is_file(), f"{path}: the committed {name} grounder (python -m grounding.make_default --model {name} ...)"
    assert path.stat().st_size <= 20 * 2 ** 20
    grounder = load_grounder(path)
    assert grounder.model.config.__class__.__name__.lower().startswith(name)
    torch.set_num_threads(1)
    tp = fp = fn = right = total = 0
    for objects, refs, obs, truth in scenes:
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

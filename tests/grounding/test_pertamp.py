"""PerTAMP: config checks, shapes and masking, one encoding for every atom, temperatures,
overfitting a tiny batch, checkpoints, the training CLI and the live grounder."""
import json

import numpy as np
import pytest
import torch

from grounding.atoms import atom_rows, predicate_index, predicates
from grounding.pertamp import PerTAMP, PerTAMPConfig
from grounding.models import load_checkpoint, save_checkpoint
from sim.predicates import all_ground_atoms
from test_ootamp import tiny_scene, assert_live_path_matches_the_cache, tiny_cache  # noqa: F401  (tiny_cache: the shared frame-cache fixture)

TINY = {"size": 16, "cameras": ["front"], "dim": 32, "latents": 8, "layers": 1, "heads": 2, "patch": 8}
OBJECTS = {"block1": "block", "block2": "block", "bowl1": "bowl"}


pytestmark = pytest.mark.usefixtures("one_thread")


def _model(seed=0, **kw):
    torch.manual_seed(seed)
    return PerTAMP(PerTAMPConfig(**{**TINY, **kw})).eval()


def _rows():
    """(2, A, 3): observation 0 every candidate atom of its three objects; observation 1 (two
    objects) those of its first two, padded with predicate -1 rows."""
    names = list(OBJECTS)
    full = atom_rows(all_ground_atoms(OBJECTS), names, converse=True)
    two = atom_rows(all_ground_atoms({n: OBJECTS[n] for n in names[:2]}), names[:2], converse=True)
    rows = torch.full((2, len(full), 3), -1)
    rows[0], rows[1, :len(two)] = full, two
    return rows


def test_config_is_checked_and_the_defaults_are_the_documented_size():
    for bad, match in [({"size": 60}, "multiple of patch"), ({"patch": 6, "size": 60}, "multiple of 4"),
                       ({"dim": 30}, "multiple of heads"), ({"cameras": ()}, "at least one camera"),
                       ({"cameras": "front"}, "not the string"), ({"cameras": ("front", "front")}, "repeat"),
                       ({"latents": 0}, "latents"), ({"decoder": 0}, "decoder"), ({"dropout": 1.0}, "dropout")]:
        with pytest.raises(ValueError, match=match):
            PerTAMPConfig(**bad)
    assert PerTAMPConfig(cameras=["front"]).cameras == ("front",)
    c = PerTAMPConfig()
    assert (c.size, c.depth, c.locate, c.converse, len(c.cameras)) == (64, True, True, True, 4)
    model = PerTAMP()
    assert 200_000 <= sum(p.numel() for p in model.parameters()) <= 420_000
    assert model.temperature.shape == (len(predicates()),)
    with pytest.raises(ValueError, match="cameras"):
        model(tiny_scene(S=16), _rows())


@pytest.mark.parametrize("depth, locate", [(True, True), (False, True), (True, False), (False, False)])
def test_shapes_masking_and_absent_objects(depth, locate):
    model = _model(depth=depth, locate=locate)
    scene, rows = tiny_scene(), _rows()
    arity = (rows[..., 1:] >= 0).sum(-1)
    assert {0, 1, 2} <= set(arity[rows[..., 0] >= 0].tolist())
    logits, where, enc = model(scene, rows, extras=True)
    assert logits.shape == rows.shape[:2] and torch.isfinite(logits).all()
    assert (where is not None) == locate and (where is None or where.shape == (2, 3, 3))
    assert ("attention" in enc) == (depth and locate)
    if depth and locate:
        assert enc["attention"].shape == (2, 3, 1, 8, 8)        # S/2 cells at the default locate_stride
        assert torch.allclose(enc["attention"].flatten(2).sum(-1), torch.ones(2, 3))
    # observation 1 has two objects: its third slot is absent, so its reference changes no logit
    other = dict(scene, references=scene["references"].clone())
    other["references"][1, 2] = torch.rand(3, 32, 32)
    again, where2 = model(other, rows)
    assert torch.allclose(again, logits, atol=1e-5)
    if locate:
        assert torch.allclose(where2[:, :2], where[:, :2], atol=1e-5) and torch.allclose(where2[0], where[0], atol=1e-5)
    # ... while a present object's reference does matter, and only to its own observation
    other["references"][1, 1] = torch.rand(3, 32, 32)
    changed = model(other, rows)[0]
    assert not torch.allclose(changed[1], logits[1], atol=1e-4) and torch.allclose(changed[0], logits[0], atol=1e-5)
    if not depth:                      # without depth the depth channels are not read at all
        blind = dict(scene, depth=torch.zeros_like(scene["depth"]), xyz=torch.zeros_like(scene["xyz"]))
        assert torch.allclose(model(blind, rows)[0], logits, atol=1e-5)


def test_one_forward_decodes_every_row_independently():
    model = _model()
    scene, rows = tiny_scene(), _rows()
    passes = []
    model.stem.register_forward_hook(lambda *_: passes.append(1))
    model.references.register_forward_hook(lambda *_: passes.append(1))
    logits, _ = model(scene, rows)
    assert len(passes) == 2                        # the pixels and the references encoded once
    perm = torch.randperm(rows.shape[1], generator=torch.Generator().manual_seed(0))
    assert torch.allclose(model(scene, rows[:, perm])[0], logits[:, perm], atol=1e-5)
    for k in (0, 7, rows.shape[1] - 1):            # a row alone decodes as it does among all rows
        assert torch.allclose(model(scene, rows[:, k:k + 1])[0][:, 0], logits[:, k], atol=1e-5)


def test_positions_are_inside_the_lifted_points():
    _, where = _model()(tiny_scene(), torch.full((2, 1, 3), -1))
    assert (where >= 0).all() and (where <= 1).all()      # a convex combination of points in [0, 1]^3


def test_temperature_divides_the_logits_by_predicate():
    model = _model()
    scene, rows = tiny_scene(), _rows()
    logits, _ = model(scene, rows)
    model.temperature[predicate_index("on")] = 2.0
    scaled, _ = model(scene, rows)
    on = rows[..., 0] == predicate_index("on")
    assert on.any() and torch.allclose(scaled[on], logits[on] / 2) and torch.equal(scaled[~on], logits[~on])


def test_a_tiny_model_overfits_a_handful_of_random_observations():
    torch.manual_seed(0)
    model = PerTAMP(PerTAMPConfig(**TINY))
    scene = tiny_scene(B=4)
    scene["count"] = torch.tensor([3, 2, 3, 2])
    rows = torch.cat([_rows(), _rows()])
    valid = rows[..., 0] >= 0
    # random truths, one per distinct (observation, predicate, a, b): converse rows repeat a row
    table = torch.rand(4, len(predicates()), 4, 4, generator=torch.Generator().manual_seed(1)) < 0.5
    pred, a, b = rows.unbind(-1)
    labels = table[torch.arange(4)[:, None], pred.clamp_min(0), a + 1, b + 1].float()
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    losses, accuracy = [], 0.0
    for step in range(500):
        logits, _ = model(scene, rows)
        loss = torch.nn.functional.binary_cross_entropy_with_logits(logits[valid], labels[valid])
        losses.append(float(loss.detach()))
        accuracy = float(((logits[valid] > 0) == (labels[valid] > 0.5)).float().mean())
        if accuracy == 1.0 and loss < 0.1 * losses[0]:
            break
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert accuracy == 1.0 and losses[-1] < 0.1 * losses[0], (step, losses[0], losses[-1], accuracy)


def test_checkpoint_round_trip(tmp_path):
    model = _model(seed=1)
    model.temperature[:] = torch.linspace(0.5, 2.0, len(model.temperature))
    save_checkpoint(tmp_path / "m.safetensors", model, "pertamp", {"note": 1})
    back, extra = load_checkpoint(tmp_path / "m.safetensors")
    assert isinstance(back, PerTAMP) and back.config == model.config and extra == {"note": 1}
    (a, pa), (b, pb) = model(tiny_scene(), _rows()), back(tiny_scene(), _rows())
    assert torch.equal(a, b) and torch.equal(pa, pb)


def test_training_cli_runs_and_the_grounder_reads_its_checkpoint(tiny_cache, tmp_path, capsys):  # noqa: F811
    from grounding.grounder import load_grounder
    from grounding.train.trainer import main
    from sim.dataset import EpisodeFile
    out = tmp_path / "run"
    assert main(["--model", "pertamp", "--data", str(tiny_cache), "--val", str(tiny_cache), "--out", str(out),
                 "--max-steps", "2", "--batch", "4", "--config", json.dumps(TINY), "--threads", "1",
                 "--no-progress"]) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["step"] == 2
    model, extra = load_checkpoint(out / "last.safetensors")
    assert isinstance(model, PerTAMP) and extra["state"]["step"] == 2
    # the live path (an Observation) gives the probabilities of the training path (the cache)
    grounder = load_grounder(out / "last.safetensors", rules=())
    path, probs, atoms = assert_live_path_matches_the_cache(grounder, tiny_cache)
    # by default the state is made consistent with the domain's definitions (grounding.consistency)
    from grounding.consistency import arrays, atoms_of, consistent
    with EpisodeFile(path) as ep:
        made = load_grounder(out / "last.safetensors").ground(ep.observation(3), ep.objects, ep.references)
    names = list(ep.objects)
    from grounding.atoms import atom_rows
    from grounding.inputs import from_observation
    with EpisodeFile(path) as ep, torch.no_grad():     # where the model located each object (the geometry rule)
        scene = from_observation(ep.observation(3), names, ep.references, model.config.size, model.config.cameras)
        _, located = grounder.model(scene, atom_rows(list(probs), names, model.config.converse)[None])
    want = atoms_of(consistent(arrays(probs, names), positions=located[0].numpy()), probs, names)
    assert made.keys() == want.keys() and np.allclose([made[a] for a in atoms], [want[a] for a in atoms], atol=1e-5)

"""OOTAMP: shapes and masking, converse consistency, overfitting a tiny dataset, checkpoints,
resumed training."""
from common.checkpoints import CheckpointError
import json
import math

import numpy as np
import pytest
import torch

from grounding.atoms import atom_rows, predicate_index
from grounding.train.cache import CacheConfig, FrameCache, build
from grounding.ootamp import OOTAMP, OOTAMPConfig
from grounding.train.trainer import Batches, TrainConfig, macro_f1, predict, train
from grounding.models import load_checkpoint, save_checkpoint
from planner import Atom
from sim.predicates import all_ground_atoms

TINY = {"size": 16, "cameras": ["front"], "dim": 32, "layers": 1, "heads": 2, "patch": 8}


def tiny_scene(B=2, N=3, C=1, S=16):
    g = torch.Generator().manual_seed(0)
    return {"rgb": torch.rand(B, C, 3, S, S, generator=g), "depth": torch.rand(B, C, 1, S, S, generator=g) + 0.5,
            "xyz": torch.rand(B, C, 3, S, S, generator=g), "robot": torch.rand(B, 8, generator=g),
            "ee": torch.rand(B, 3, generator=g), "references": torch.rand(B, N, 3, 32, 32, generator=g),
            "count": torch.tensor([N, N - 1])}


def test_rows_cover_arities_0_to_2_and_converse_pairs():
    objects = {"block1": "block", "bowl1": "bowl"}
    atoms = all_ground_atoms(objects)
    rows = atom_rows(atoms, list(objects))
    by = {str(a): r.tolist() for a, r in zip(atoms, rows)}
    assert by["(free)"] == [predicate_index("free"), -1, -1]
    assert by["(clear block1)"] == [predicate_index("clear"), 0, -1]
    assert by["(in block1 bowl1)"] == [predicate_index("in"), 0, 1]
    conv = {str(a): r.tolist() for a, r in zip(atoms, atom_rows(atoms, list(objects), converse=True))}
    assert conv["(right block1 bowl1)"] == conv["(left bowl1 block1)"] == [predicate_index("left"), 1, 0]
    with pytest.raises(ValueError, match="jar1"):
        atom_rows([Atom("open", "jar1")], list(objects))


@pytest.mark.parametrize("depth, locate", [(True, True), (False, True), (True, False)])
def test_shapes_masking_and_absent_objects(depth, locate):
    torch.manual_seed(0)
    model = OOTAMP(OOTAMPConfig(**{**TINY, "cameras": ("front",), "depth": depth, "locate": locate})).eval()
    scene = tiny_scene()
    objects = ["block1", "block2", "bowl1"]
    rows = atom_rows(all_ground_atoms({o: "block" if "block" in o else "bowl" for o in objects}), objects, True)
    rows = torch.stack([rows, rows])
    logits, where = model(scene, rows)
    assert logits.shape == rows.shape[:2] and torch.isfinite(logits).all()
    assert (where is not None) == locate and (where is None or where.shape == (2, 3, 3))
    # the second observation has two objects: its third slot is masked, so changing that
    # reference changes nothing about observation 2's atoms over the first two objects
    other = dict(scene, references=scene["references"].clone())
    other["references"][1, 2] = 0.0
    keep = (rows[1, :, 1] < 2) & (rows[1, :, 2] < 2)
    assert torch.allclose(model(other, rows)[0][1, keep], logits[1, keep], atol=1e-5)


def test_positions_are_inside_the_lifted_points():
    model = OOTAMP(OOTAMPConfig(**{**TINY, "cameras": ("front",)})).eval()
    scene = tiny_scene()
    _, where = model(scene, torch.full((2, 1, 3), -1))
    assert (where >= 0).all() and (where <= 1).all()      # a convex combination of points in [0, 1]^3


def test_a_located_window_ignores_attention_that_leaks_onto_another_object():
    from grounding.encoders import locate
    xyz = torch.tensor([[[0.0, 0.0, 0.0], [0.01, 0.0, 0.0], [0.5, 0.0, 0.0]]])          # two near points, one far
    keys = torch.eye(3)[None] * torch.tensor([3.0, 3.0, 2.2]).log()[None, :, None] * math.sqrt(3)
    query = torch.ones(1, 1, 3)                                                          # attention 0.36/0.36/0.27
    valid = torch.ones(1, 3, dtype=torch.bool)
    whole, _, att = locate(query, keys, xyz, valid)
    near, spread, att2 = locate(query, keys, xyz, valid, window=0.05)
    assert float(whole[0, 0, 0]) > 0.1                                                   # pulled towards the far point
    assert float(near[0, 0, 0]) == pytest.approx(0.005, abs=1e-4) and float(spread[0, 0, 0]) < 0.01
    assert torch.equal(att, att2)                                                        # the attention is the whole one


@pytest.fixture(scope="module")
def tiny_cache(tmp_path_factory):
    from sim.generate import main as generate
    root = tmp_path_factory.mktemp("tiny")
    assert generate(["--tasks", "stack_blocks", "--episodes", "1", "--samples", "0", "--size", "32",
                     "--cameras", "front", "--no-progress", "--out", str(root / "demos")]) == 0
    return build(root / "demos", root / "cache", CacheConfig(size=16, cameras=("front",)), progress=False)


def test_a_tiny_model_overfits_a_tiny_dataset(tiny_cache, tmp_path):
    cache = FrameCache(tiny_cache)
    result = train("ootamp", str(tiny_cache), str(tmp_path / "run"), str(tiny_cache), minutes=10,
                   config=TrainConfig(batch=len(cache), lr=1e-2, eval_every=200, val_observations=64, mask_weight=0.0,
                                      augment=False),
                   model_config=TINY, progress=False, max_steps=600, threads=1)
    model, _ = load_checkpoint(tmp_path / "run" / "last.safetensors")
    p, y, ids = predict(model, Batches(cache, model.config.cameras, model.config.converse), np.arange(len(cache)), "cpu")
    # near-perfect rather than perfect: the rendered frames and float kernels differ a little
    # between machines, and a step budget this small leaves a few atoms at the margin on some
    wrong = int(((p >= 0.5) != (y > 0.5)).sum())
    assert wrong <= 0.01 * len(y) and wrong < 0.1 * int((y > 0.5).sum()), (wrong, result)
    assert macro_f1(p, y, ids)[0] >= 0.97, result


@pytest.mark.parametrize("stride", [2, 4])
def test_locate_attends_over_cells_of_its_stride(stride):
    model = OOTAMP(OOTAMPConfig(**{**TINY, "cameras": ("front",), "locate_stride": stride})).eval()
    _, _, enc = model(tiny_scene(S=16), torch.full((2, 1, 3), -1), extras=True)
    assert enc["attention"].shape == (2, 3, 1, 16 // stride, 16 // stride)
    assert (model.fine is not None) == (stride == 2)
    with pytest.raises(ValueError, match="locate_stride"):
        OOTAMPConfig(locate_stride=3)


def test_a_checkpoint_from_before_locate_stride_loads_at_stride_4(tmp_path):
    """Checkpoints whose config has no locate_stride (the committed interim one) located at S/4."""
    import dataclasses
    from safetensors.torch import load_file, save_file
    model = OOTAMP(OOTAMPConfig(**{**TINY, "cameras": ("front",), "locate_stride": 4})).eval()
    save_checkpoint(tmp_path / "m.safetensors", model, "ootamp")
    config = {k: v for k, v in dataclasses.asdict(model.config).items() if k != "locate_stride"}
    meta = {"format": "tampil-grounder", "model": "ootamp", "config": json.dumps(config), "extra": "{}"}
    save_file(load_file(str(tmp_path / "m.safetensors")), str(tmp_path / "old.safetensors"), metadata=meta)
    back, _ = load_checkpoint(tmp_path / "old.safetensors")
    assert back.config.locate_stride == 4
    rows = torch.tensor([[[predicate_index("on"), 0, 1]]] * 2)
    assert torch.equal(model(tiny_scene(), rows)[0], back(tiny_scene(), rows)[0])


def test_checkpoint_round_trip_and_bad_files(tmp_path):
    torch.manual_seed(1)
    model = OOTAMP(OOTAMPConfig(**{**TINY, "cameras": ("front",)})).eval()
    model.temperature[:] = torch.linspace(0.5, 2.0, len(model.temperature))
    save_checkpoint(tmp_path / "m.safetensors", model, "ootamp", {"note": 1})
    back, extra = load_checkpoint(tmp_path / "m.safetensors")
    rows = torch.tensor([[[predicate_index("on"), 0, 1], [predicate_index("free"), -1, -1]]] * 2)
    assert extra == {"note": 1}
    assert torch.equal(model(tiny_scene(), rows)[0], back(tiny_scene(), rows)[0])
    (tmp_path / "bad.safetensors").write_bytes(b"\x00" * 64)
    with pytest.raises(CheckpointError, match=r"bad\.safetensors"):
        load_checkpoint(tmp_path / "bad.safetensors")
    from safetensors.torch import save_file
    save_file({"x": torch.zeros(1)}, str(tmp_path / "foreign.safetensors"))
    with pytest.raises(CheckpointError, match="not a tampil grounder checkpoint"):
        load_checkpoint(tmp_path / "foreign.safetensors")
    with pytest.raises(CheckpointError, match="no such checkpoint"):
        load_checkpoint(tmp_path / "missing.safetensors")


def test_training_killed_and_resumed_continues_from_the_last_checkpoint(tiny_cache, tmp_path):
    cfg = TrainConfig(batch=4, eval_every=5, val_observations=8, object_colour=0.5)
    first = train("ootamp", str(tiny_cache), str(tmp_path), str(tiny_cache), 10, cfg, TINY, progress=False, max_steps=10,
                  threads=1)
    assert first["step"] == 10
    _, extra = load_checkpoint(tmp_path / "last.safetensors")
    assert extra["state"]["step"] == 10
    again = train("ootamp", str(tiny_cache), str(tmp_path), str(tiny_cache), 10, cfg, TINY, resume=True,
                  progress=False, max_steps=15, threads=1)
    assert again["step"] == 15
    steps = [int(line.split(",")[0]) for line in (tmp_path / "log.csv").read_text().splitlines()[1:]]
    assert steps == [5, 10, 15]


def test_init_fine_tunes_a_checkpoint_with_its_calibration_reset(tiny_cache, tmp_path):
    torch.manual_seed(1)
    start = OOTAMP(OOTAMPConfig(**{**TINY, "cameras": ("front",)}))
    start.temperature.fill_(2.0)
    save_checkpoint(tmp_path / "start.safetensors", start, "ootamp")
    cfg = TrainConfig(batch=4, eval_every=1, val_observations=8, lr=0.0)     # lr 0: the weights stay as they start
    train("ootamp", str(tiny_cache), str(tmp_path / "run"), str(tiny_cache), 10, cfg, None, progress=False,
          max_steps=1, threads=1, init=str(tmp_path / "start.safetensors"))
    model, extra = load_checkpoint(tmp_path / "run" / "last.safetensors")
    assert extra["init"] == str(tmp_path / "start.safetensors")
    theirs = start.state_dict()
    for k, v in model.state_dict().items():
        assert torch.equal(v, torch.ones_like(v)) if k == "temperature" else torch.equal(v, theirs[k]), k
    with pytest.raises(ValueError, match="not a pertamp"):
        train("pertamp", str(tiny_cache), str(tmp_path / "b"), str(tiny_cache), 10, cfg, None, progress=False,
              max_steps=1, threads=1, init=str(tmp_path / "start.safetensors"))


def test_learned_grounder_grounds_a_live_observation_like_the_cache(tiny_cache, tmp_path):
    """The runner's path (a live Observation) and the training path (the cache) give the same
    probabilities for the same observation; the interface takes no masks or poses."""
    import inspect

    from grounding.grounder import load_grounder
    from integration.interfaces import Grounder
    torch.manual_seed(0)
    model = OOTAMP(OOTAMPConfig(**{**TINY, "cameras": ("front",)})).eval()
    save_checkpoint(tmp_path / "g.safetensors", model, "ootamp")
    grounder = load_grounder(tmp_path / "g.safetensors", rules=())     # the model's own probabilities
    assert isinstance(grounder, Grounder) and list(inspect.signature(grounder.ground).parameters) == [
        "observation", "objects", "references"]
    assert_live_path_matches_the_cache(grounder, tiny_cache)


def test_metrics_on_a_hand_made_confusion_case():
    from grounding.evaluate.metrics import fit_calibration, metrics
    on, left = predicate_index("on"), predicate_index("left")
    # observation 0: on TP, on FP, left TN; observation 1: on FN, left TP, left TN (confident)
    s = {"p": np.array([0.9, 0.8, 0.1, 0.2, 0.7, 0.0]), "y": np.array([1, 0, 0, 1, 1, 0.0]),
         "pred": np.array([on, on, left, on, left, left]), "obs": np.array([0, 0, 0, 1, 1, 1]),
         "atom": np.arange(6)}
    m = metrics(s)
    assert m["totals"] == {"tp": 2, "tn": 2, "fp": 1, "fn": 1}
    assert m["per_predicate"]["on"]["precision"] == 0.5 and m["per_predicate"]["on"]["recall"] == 0.5
    assert m["per_predicate"]["left"]["f1"] == 1.0 and m["macro_f1"] == pytest.approx(0.75)
    assert m["exact_state"] == 0.0 and m["precision"] == pytest.approx(2 / 3)
    # ECE: bins of width 1/15; each atom its own bin here -> mean |p - y|
    assert m["ece"] == pytest.approx(np.mean(np.abs(s["p"] - s["y"])))
    # Platt scaling: "on" said 0.7 for every atom while a fifth are true (a balanced model's rare
    # predicate): the bias brings the probability down to the rate; right rows fit left's pair
    rng = np.random.default_rng(0)
    n = 500
    y = (rng.random(n) < 0.2).astype(float)
    right = predicate_index("right")
    s2 = {"p": np.where(np.arange(n) % 2, 0.7, 0.3 + 0.6 * y), "y": y,
          "pred": np.where(np.arange(n) % 2, on, right), "obs": np.zeros(n, int), "atom": np.arange(n)}
    T, b = fit_calibration(s2)
    calibrated = 1 / (1 + np.exp(-(np.log(0.7 / 0.3) / T[on] + b[on])))
    assert calibrated == pytest.approx(y[1::2].mean(), abs=0.02)
    assert T[left] < 1.0 and b[right] == 0.0 and T[right] == 1.0    # right's atoms calibrate left


def test_evaluate_cli_writes_the_report(tiny_cache, tmp_path):
    from grounding.evaluate.metrics import main as evaluate
    torch.manual_seed(0)
    save_checkpoint(tmp_path / "g.safetensors", OOTAMP(OOTAMPConfig(**{**TINY, "cameras": ("front",)})), "ootamp")
    assert evaluate([str(tmp_path / "g.safetensors"), "--data", str(tiny_cache), "--out", str(tmp_path / "ev"),
                     "--json", str(tmp_path / "m.json"), "--calibrate", str(tiny_cache)]) == 0
    m = json.loads((tmp_path / "m.json").read_text())
    assert {"macro_f1", "per_predicate", "exact_state", "ece", "precision"} <= set(m)
    assert all({"precision", "recall", "f1"} <= set(v) for v in m["per_predicate"].values())
    assert "right" in m["per_predicate"] and "behind" in m["per_predicate"]
    for f in ("metrics.md", "per_predicate.png", "reliability.png", "calibrated.safetensors"):
        assert (tmp_path / "ev" / f).is_file(), f
    assert "thesis" in (tmp_path / "ev" / "metrics.md").read_text()
    assert evaluate([str(tmp_path / "nope.safetensors"), "--data", str(tiny_cache), "--out", str(tmp_path)]) == 2


def test_mask_targets_are_each_objects_share_of_the_cells():
    from grounding.train.trainer import mask_targets
    masks = torch.zeros(1, 2, 8, 8, dtype=torch.uint8)
    masks[0, 0, :2, :2] = 1            # object slot 0: one whole 4x4 cell's corner in camera 0 ...
    masks[0, 1, 4:, 4:] = 1            # ... and a whole cell in camera 1
    masks[0, 1, 0, 0] = 2              # object slot 1: one pixel
    t = mask_targets(masks, 3, 4)      # (B, N, C, 2, 2); slot 2 is nowhere
    assert t.shape == (1, 3, 2, 2, 2)
    assert torch.allclose(t[0].flatten(1).sum(-1), torch.tensor([1.0, 1.0, 0.0]))
    assert t[0, 0, 0, 0, 0] == pytest.approx(4 / 20) and t[0, 0, 1, 1, 1] == pytest.approx(16 / 20)
    assert t[0, 1, 1, 0, 0] == 1.0


def test_mask_supervision_teaches_where_each_object_is(tiny_cache, tmp_path):
    """Mask supervision teaches the soft segmentation where each object is."""
    from grounding.train.trainer import loss_fn
    cache = FrameCache(tiny_cache)
    torch.manual_seed(0)
    model = OOTAMP(OOTAMPConfig(**{**TINY, "cameras": ("front",)}))
    batches = Batches(cache, ("front",), True)
    cfg = TrainConfig(mask_weight=1.0, locate_weight=0.0)
    opt = torch.optim.Adam(model.parameters(), lr=1e-2)
    batch = batches.get(np.arange(min(8, len(cache))))
    first = None
    for _ in range(60):
        loss, parts = loss_fn(model, batch, None, cfg, "cpu")
        first = parts["mask_ce"] if first is None else first
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert parts["mask_ce"] < 0.7 * first


def test_the_learning_rate_warms_up_and_decays_over_the_budget():
    cfg = TrainConfig(lr=1e-3)
    assert cfg.lr_at(0.0) == 0.0 and cfg.lr_at(0.02) == pytest.approx(1e-3, rel=1e-3)
    assert cfg.lr_at(0.5) == pytest.approx(0.5e-3, rel=0.05) and cfg.lr_at(1.0) == pytest.approx(0.0, abs=1e-12)
    assert TrainConfig(lr=1e-3, schedule="constant").lr_at(0.9) == 1e-3
    with pytest.raises(ValueError, match="schedule"):
        TrainConfig(schedule="step")


def test_validation_holds_out_training_episodes_per_task_never_the_test_split():
    from types import SimpleNamespace
    from grounding.train.trainer import episode_observations, held_out_episodes
    episodes = [{"task": t, "start": 10 * i, "steps": 10} for i, t in enumerate(["a"] * 40 + ["b"] * 20 + ["c"])]
    cache = SimpleNamespace(episodes=episodes)
    held = held_out_episodes(cache, 0.05, seed=0)
    assert held == held_out_episodes(cache, 0.05, seed=0) != held_out_episodes(cache, 0.05, seed=1)
    tasks = [episodes[e]["task"] for e in held]
    assert tasks.count("a") == 2 and tasks.count("b") == 1 and "c" not in tasks   # a task's only episode trains
    obs = episode_observations(cache, held)
    assert len(obs) == 30 and all(episodes[e]["start"] <= o for e in held[:1] for o in obs[:10])
    assert held_out_episodes(cache, 0.0, seed=0) == []


def test_learned_grounding_latency_of_a_six_object_state(benchmark):
    """One forward pass grounds every atom of a 6-object scene (the committed checkpoint when there
    is one, else an untrained default-size OOTAMP: the cost is the same).

        pytest tests/grounding/test_ootamp.py -k latency --benchmark-enable
    """
    from pathlib import Path
    from grounding.grounder import LearnedGrounder, load_grounder
    from sim.cameras import CameraConfig
    from sim.references import canonical_views
    from sim.scene import random_scene
    from sim.world import World, WorldConfig
    shipped = Path(__file__).resolve().parents[2] / "grounding" / "checkpoints" / "grounder.safetensors"
    grounder = load_grounder(shipped) if shipped.is_file() else LearnedGrounder(OOTAMP(OOTAMPConfig()))
    scene = random_scene(3, ("block", "block", "block", "cup", "bowl", "lid"))
    world = World(scene, WorldConfig(cameras=CameraConfig()))
    obs = world.observe()
    objects = {o.name: o.pddl_type for o in scene.objects}
    refs = dict(canonical_views(scene))
    torch.set_num_threads(1)
    probabilities = benchmark(grounder.ground, obs, objects, refs)
    assert len(probabilities) == len(all_ground_atoms(objects)) > 6 * 5 * 6


def assert_live_path_matches_the_cache(grounder, tiny_cache):
    """The live path (an Observation) gives the probabilities of the training path (the frame cache):
    (the episode file, the live probabilities, its atoms)."""
    from sim.dataset import EpisodeFile, episode_files
    cache = FrameCache(tiny_cache)
    e = cache.episodes[0]
    path = next(p for p in episode_files(tiny_cache.parent / "demos") if p.name == e["path"].split("/")[-1])
    with EpisodeFile(path) as ep:
        probs = grounder.ground(ep.observation(3), ep.objects, ep.references)
        atoms = list(ep.atoms)
    p, _, _ = predict(grounder.model, Batches(cache, grounder.model.config.cameras, True), np.array([e["start"] + 3]), "cpu")
    assert np.allclose([probs[a] for a in atoms], p, atol=1e-5)
    return path, probs, atoms

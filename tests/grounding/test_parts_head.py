"""grounding.parts_head: features from the refined parts, fitting, files, and the grounder that uses one."""
from common.checkpoints import CheckpointError
import numpy as np
import pytest

from grounding.refine import RefineConfig
import torch

from grounding import parts_head as H
from grounding.train import fit_head as F
from grounding.refine import SHAPE_FIELDS, Parts
from planner import Atom


def shape(x, y, half, top, bottom=0.0, points=200):
    """A `SHAPE_FIELDS` row of an axis-aligned part."""
    row = dict(x_lo=x - half, x_hi=x + half, y_lo=y - half, y_hi=y + half, bottom=bottom, top=top,
               low=bottom + 0.1 * (top - bottom), high=top - 0.001, log_points=np.log(points), above_table=0.0, shift=0.002)
    return np.array([row[k] for k in SHAPE_FIELDS])


def test_features_zero_fill_a_missing_argument_and_read_the_pair():
    config = H.HeadConfig()
    shapes = np.stack([shape(0.0, 0.0, 0.02, 0.08, 0.04), shape(0.0, 0.0, 0.02, 0.04), np.full(len(SHAPE_FIELDS), np.nan)])
    type_ids = np.array([H.types().index(k) for k in ("block", "block", "cup")])
    on, clear, above = (config.predicates.index(p) for p in ("on", "clear", "above"))
    x = H.features(config, np.array([0.9, 0.2, 0.5]), np.array([on, clear, above]),
                   np.array([[0, 1], [1, -1], [0, 2]]), shapes, np.array([0.06, 0.02, 0.05]), type_ids)
    assert x.shape == (3, config.width) and np.isfinite(x).all()
    assert x[0, 0] == pytest.approx(np.log(0.9 / 0.1), rel=1e-5)
    width = len(H._OBJECT) + len(H.types())
    second = slice(1 + len(config.predicates) + width, 1 + len(config.predicates) + 2 * width)
    assert not x[1, second].any()                                # clear(x): no second argument
    pair = x[:, -len(H._PAIR):]
    assert pair[0, 0] == 1 and pair[0, 2] == pytest.approx(0.0, abs=1e-6)   # block 0 starts where block 1 ends
    assert not pair[2].any()                                     # the cup's part was not found
    first = slice(1 + len(config.predicates), 1 + len(config.predicates) + width)
    assert x[2, first][0] == 1 and x[2, second][0] == 0          # found flags


def synthetic(rng, n):
    """open(button) rows whose truth is the part's height (pressed: the cap 1.2 cm lower), the
    grounder's probability a coin flip: only the part can tell."""
    config = H.HeadConfig(predicates=("open",), members=2, epochs=40)
    pressed = rng.random(n) < 0.5
    tops = np.where(pressed, 0.033, 0.045) + rng.normal(0, 0.001, n)
    rows = [H.features(config, np.array([0.5]), np.array([0]), np.array([[0, -1]]),
                       shape(0.0, 0.0, 0.025, t)[None], np.array([0.03]), np.array([H.types().index("button")]))
            for t in tops]
    return config, np.concatenate(rows), pressed


def test_a_head_learns_what_only_the_part_shows():
    rng = np.random.default_rng(0)
    config, x, y = synthetic(rng, 600)
    head = F.fit(x, y, config)
    _, x_new, y_new = synthetic(rng, 200)
    assert ((head.probabilities(x_new) >= 0.5) == y_new).mean() > 0.95


def test_file_round_trip_and_clear_errors(tmp_path):
    rng = np.random.default_rng(1)
    config, x, y = synthetic(rng, 100)
    head = F.fit(x, y, config)
    grounder = tmp_path / "g.safetensors"
    grounder.write_bytes(b"a grounder")
    path = H.head_path(grounder)
    assert path.name == "g.head.safetensors"
    F.save(path, head, {"grounder_sha256_16": H.sha256_16(grounder)})
    again = H.load(path, grounder)
    assert again.config == head.config and again.refine == RefineConfig()     # a head saved without its refinement
    np.testing.assert_array_equal(again.probabilities(x), head.probabilities(x))
    from dataclasses import asdict
    searched = RefineConfig(search=0.3)
    F.save(path, head, {"grounder_sha256_16": H.sha256_16(grounder), "refine": asdict(searched)})
    assert H.load(path, grounder).refine == searched             # what the grounder then refines with
    F.save(path, head, {"grounder_sha256_16": H.sha256_16(grounder), "refine": {"search": -1.0}})
    with pytest.raises(CheckpointError, match="refinement settings"):
        H.load(path, grounder)
    F.save(path, head, {"grounder_sha256_16": H.sha256_16(grounder)})
    other = tmp_path / "other.safetensors"
    other.write_bytes(b"another grounder")
    with pytest.raises(CheckpointError, match="fitted to grounder sha256"):
        H.load(path, other)
    bad = tmp_path / "bad.head.safetensors"
    bad.write_bytes(b"not safetensors")
    with pytest.raises(CheckpointError, match="bad.head.safetensors"):
        H.load(bad)
    from common import checkpoints as checkpoint
    checkpoint.write(tmp_path / "foreign.safetensors", {"w": torch.zeros(1)}, {"format": "something-else"})
    with pytest.raises(CheckpointError, match="not a tampil parts head"):
        H.load(tmp_path / "foreign.safetensors")


def test_revise_state_changes_only_the_heads_predicates():
    rng = np.random.default_rng(2)
    config, x, y = synthetic(rng, 200)
    head = F.fit(x, y, config)
    objects = {"button1": "button", "block1": "block"}
    parts = Parts(np.array([[0.0, 0.0, 0.03], [0.2, 0.0, 0.02]]), np.full((2, 2, 2), np.nan),
                  np.stack([shape(0.0, 0.0, 0.025, 0.033), shape(0.2, 0.0, 0.02, 0.04)]), 0.0)
    state = {Atom("open", ("button1",)): 0.5, Atom("clear", ("block1",)): 0.7}   # a coin flip, as fitted
    out = head.revise_state(state, objects, parts)
    assert out[Atom("clear", ("block1",))] == 0.7
    assert out[Atom("open", ("button1",))] > 0.5                  # the cap stands low: pressed


def test_cached_features_match_the_live_ones(tiny_demos, tmp_path):
    from grounding.train.cache import CacheConfig, FrameCache, build
    from grounding.refine import refine_cached
    cache = FrameCache(build(tiny_demos / "train", tmp_path / "cache", CacheConfig(size=32, cameras=("front",)),
                             progress=False))
    e = cache.episodes[0]
    atoms = [Atom.parse(a) for a in e["atoms"]]
    m = e["start"]
    n = len(e["objects"])
    located = np.full((len(cache), n, 3), np.nan)
    located[m] = cache.array("poses")[m, :n, :3, 3]               # any centres will do here
    config = H.HeadConfig()
    from grounding.atoms import predicates
    s = {"p": np.full(len(atoms), 0.3), "pred": np.array([predicates().index(a.name) for a in atoms]),
         "obs": np.full(len(atoms), m), "atom": np.arange(len(atoms)), "located": located}
    parts = refine_cached(cache, located, cache)
    rows, x = F.cached_features(config, s, parts, cache)
    assert len(rows) == sum(a.name in config.predicates for a in atoms)
    head = H.PartsHead(config)
    live = head.revise_state({a: 0.3 for a in atoms}, dict(zip(e["objects"], e["types"])),
                             Parts(parts.centres[m], parts.extents[m], parts.shapes[m], parts.table[m]))
    np.testing.assert_allclose(F.revise_scores(head, s, parts, cache)[rows], [live[atoms[i]] for i in rows], rtol=1e-5)


def test_an_object_of_a_foreign_type_is_a_clear_error():
    head = H.PartsHead(H.HeadConfig(members=1))
    parts = Parts(np.zeros((1, 3)), np.full((1, 2, 2), np.nan), np.full((1, len(SHAPE_FIELDS)), np.nan), 0.0)
    with pytest.raises(ValueError, match="object type.*spaceship"):
        head.revise_state({Atom("clear", ("x",)): 0.5}, {"x": "spaceship"}, parts)

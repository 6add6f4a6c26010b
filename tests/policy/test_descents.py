"""Samples after the approach (policy.descents) and the two-step fine stage that learns from them:
the expert's second keypoint from a perturbed approach, shards assembled into a fine cache, the step
embedding (a warm start keeps the first keypoint's answer), the stage refining step 1 live."""
import dataclasses
import json

import numpy as np
import pytest
import torch

from policy.train.descents import DescentConfig, collect, main, perturbed
from policy.train.fine import FineBatches, FineCache, FineTrainConfig, build_cache, evaluate, train
from policy.fine import FineConfig, FineNet, FineStage, load_checkpoint, save_checkpoint
from sim.dataset import DatasetError

SMALL = DescentConfig(per_action=2, size=32, cameras=("front", "wrist"))
STAGE = FineConfig(cameras=("front", "wrist"), size=32, window=8, dim=16, width=8)


@pytest.fixture(scope="module")
def descents(tmp_path_factory):
    out = tmp_path_factory.mktemp("descents") / "cache"
    summary = collect(out, ["pick_and_lift"], 2, SMALL, progress=False)
    return out, summary


def test_a_perturbed_approach_stays_within_its_bounds():
    from sim.keypoint import Keypoint
    rng = np.random.default_rng(0)
    k = Keypoint(np.array([0.5, 0.0, 0.2]), np.array([0.0, 1.0, 0.0, 0.0]), True)
    moved = [perturbed(k, rng, DescentConfig(noise=0.05, noise_max=0.03)) for _ in range(50)]
    d = np.array([np.linalg.norm(m.position - k.position) for m in moved])
    assert d.max() <= 0.03 + 1e-9 and d.min() > 0 and all(m.gripper_open for m in moved)
    turn = [np.degrees(np.arccos(np.clip((np.trace(k.rotation().T @ m.rotation()) - 1) / 2, -1, 1))) for m in moved]
    assert 0 < max(turn) <= 25.0 + 1e-6
    with pytest.raises(ValueError, match="per-action"):
        DescentConfig(per_action=0)


def test_samples_are_the_experts_second_keypoint_seen_from_a_perturbed_approach(descents):
    from policy.model import actions
    from sim.expert import GENERATORS, Expert, Context
    from sim.generate import GenerationConfig, episode_seed, start_episode
    out, summary = descents
    cache = FineCache(out)
    assert summary["per_action"] == {"pick": 4} and len(cache) == 4        # lift has no second keypoint
    a = cache.arrays
    assert (np.asarray(a["step"]) == 1).all() and (np.asarray(a["frame"]) == -1).all()
    assert (np.asarray(a["action"]) == actions().index("pick")).all() and cache.cameras == ("front", "wrist")
    assert a["rgb"].shape == (4, 2, 32, 32, 3) and a["depth"].dtype == np.uint16 and (np.asarray(a["count"]) == 1).all()
    # the label: the expert's second pick keypoint of the same scene, recomputed
    shard = json.loads(str(np.load(out / "shards" / "pick_and_lift_0000.npz")["summary"]))
    start = start_episode("pick_and_lift", shard["seed"], GenerationConfig(size=32, cameras=("front", "wrist")))
    expert = Expert(start.world, start.atoms, seed=shard["seed"], record=False)
    segs = GENERATORS["pick"](Context(expert, list(start.plan[1:])), start.plan[0].args)
    assert np.allclose(a["keypoint"][0, :3], segs[1].keypoint.position, atol=1e-4)
    assert np.allclose(a["keypoint"][1, :3], a["keypoint"][0, :3], atol=1e-4)
    assert np.asarray(a["episode"]).tolist() == [0, 0, 1, 1]
    # the wrist camera rides the hand: the two approaches differ, each near the expert's
    wrist = np.asarray(a["X_WC"])[:2, 1, :3, 3]
    assert np.linalg.norm(wrist[0] - wrist[1]) > 1e-3
    assert np.linalg.norm(wrist - segs[0].keypoint.position, axis=1).max() < 0.3
    assert shard["seed"] == episode_seed(0, "descents", "pick_and_lift", 0, 0)


def test_collection_resumes_and_the_cli_refuses_bad_input(descents, capsys):
    out, _ = descents
    shard = next((out / "shards").glob("*.npz"))
    stamp = shard.stat().st_mtime_ns
    collect(out, ["pick_and_lift"], 2, SMALL, progress=False)
    assert shard.stat().st_mtime_ns == stamp
    with pytest.raises(SystemExit) as e:
        main(["--help"])
    assert e.value.code == 0
    assert main(["--out", str(out), "--tasks", "nope"]) == 2
    assert "unknown nope" in capsys.readouterr().err


def test_a_two_step_stage_learns_from_both_and_refines_the_descent_live(descents, tiny_demos, tmp_path):
    from grounding.train.cache import CacheConfig, build
    out, _ = descents
    build(tiny_demos / "train", tmp_path / "frames", CacheConfig(size=16, cameras=("front", "wrist")), progress=False)
    build_cache(tmp_path / "frames", tmp_path / "first", progress=False)
    with pytest.raises(DatasetError, match="--steps 2"):
        FineBatches([FineCache(out)], STAGE)
    two = dataclasses.replace(STAGE, steps=2)
    batches = FineBatches([FineCache(tmp_path / "first"), FineCache(out)], two)
    inputs, _ = batches.get(np.arange(len(batches)), np.random.default_rng(0))
    assert inputs["step"].tolist() == [0] * (len(batches) - 4) + [1] * 4
    # a warm start from a one-step stage: the step embedding starts at zero, the first keypoint's answer kept
    torch.manual_seed(0)
    one = FineNet(STAGE)
    for p in one.parameters():
        p.data.normal_(0, 0.1)
    save_checkpoint(tmp_path / "one.safetensors", one)
    tc = FineTrainConfig(batch=4, eval_every=5, val_fraction=0.0)
    train(f"{tmp_path / 'first'},{out}", tmp_path / "run", 10, dataclasses.replace(tc, lr=1e-12), two,
          progress=False, max_steps=1, threads=1, init=tmp_path / "one.safetensors")
    warm, _ = load_checkpoint(tmp_path / "run" / "last.safetensors")
    assert warm.config.steps == 2 and warm.config.descents == ("pick",)          # what the data showed
    first = np.flatnonzero(batches.step == 0)
    x, _ = batches.get(first, np.random.default_rng(1))
    with torch.no_grad():
        a = one(**{k: v for k, v in x.items() if k != "step"})["delta"]
        b = warm.eval()(**x)["delta"]
    assert torch.allclose(a, b, atol=1e-5)
    with pytest.raises(ValueError, match="architecture"):
        train(str(out), tmp_path / "run2", 10, tc, dataclasses.replace(two, window=4), progress=False, max_steps=1,
              init=tmp_path / "one.safetensors")
    # live: step 1 of an action it descends onto is refined, and the step changes the answer
    with torch.no_grad():
        warm.step.weight.normal_(0, 1.0)
    stage = FineStage(warm)
    assert stage.corrects("pick", 0) and stage.corrects("pick", 1) and not stage.corrects("pick", 2)
    assert not stage.corrects("lift", 1)
    from sim.dataset import EpisodeFile, episode_files
    from sim.keypoint import Keypoint
    with EpisodeFile(episode_files(tiny_demos / "train")[0]) as ep:
        obs, refs = ep.observation(0), ep.references
    k = Keypoint(np.array([0.5, 0.0, 0.1]), np.array([0.0, 1.0, 0.0, 0.0]), True)
    k0, k1 = (stage.correct(obs, "pick", [refs["block1"]], k, s) for s in (0, 1))
    assert not np.allclose(k0.position, k1.position)
    with pytest.raises(ValueError, match="first 1 keypoint"):
        FineStage(one).correct(obs, "pick", [refs["block1"]], k, 1)
    with pytest.raises(ValueError, match="only with steps 2"):
        FineConfig(descents=("pick",))
    with pytest.raises(DatasetError, match="no coarse"):
        evaluate(tmp_path / "run" / "last.safetensors", tmp_path / "none", str(out), tmp_path / "ev")

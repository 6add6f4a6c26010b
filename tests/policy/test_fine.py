"""The fine stage (policy.fine): windows around a point, the model's shapes, a fine cache of the
first keypoints, a tiny stage learning to correct a coarse keypoint, resume, checkpoints, and the
learned policy refining only an action's first keypoint."""
from common.checkpoints import CheckpointError
import json

import numpy as np
import pytest
import torch

from grounding.train.cache import CacheConfig, build
from policy.fine import (CHANNELS, FINE_ACTIONS, FineConfig, FineNet, FineStage, context_map, load_checkpoint,
                         save_checkpoint, window)
from policy.train.fine import FineBatches, FineCache, build_cache, main, predict, train
from sim.dataset import DatasetError

TINY = FineConfig(cameras=("front",), size=32, window=8, dim=16, width=8)


@pytest.fixture(scope="module")
def tiny(tiny_demos, tmp_path_factory):
    """The tiny dataset's two training episodes (at 32 px): a frame cache of the front camera at 16 px
    and the fine cache of its first keypoints."""
    root = tmp_path_factory.mktemp("fine")
    build(tiny_demos / "train", root / "frames", CacheConfig(size=16, cameras=("front",)), progress=False)
    build_cache(root / "frames", root / "fine", progress=False)
    return root


def _camera(width=64):
    from sim.cameras import intrinsics
    K = intrinsics(width, width, np.deg2rad(50.0))
    X_WC = np.eye(4)
    X_WC[:3, :3] = np.diag([1.0, -1.0, -1.0])      # looking straight down from 1 m
    X_WC[2, 3] = 1.0
    return K, X_WC


def test_a_window_centres_the_point_and_lifts_its_pixels_relative_to_it():
    K, X_WC = _camera()
    rgb = np.full((64, 64, 3), 200, np.uint8)
    depth = np.full((64, 64), 1000, np.uint16)                   # the table plane z = 0
    p = np.array([0.05, -0.03, 0.0])
    x, rel = window(rgb, depth, K, X_WC, p, 16, 0.1)
    assert x.shape == (CHANNELS, 16, 16) and rel.shape == (3, 16, 16)
    assert x[6].all() and np.allclose(x[:3], 200 / 255)
    centre = rel[:, 7:9, 7:9].reshape(3, -1)
    assert np.abs(centre).max() < 0.02                          # the pixels around the centre are at p
    assert np.abs(rel[2]).max() < 1e-6                          # all on the plane of p
    up = window(rgb, depth, K, X_WC, p + [0, 0, 0.2], 16, 0.1)[1]
    assert np.allclose(up[2], -0.2, atol=1e-6)                  # p above the table: the table is 20 cm below it
    off, rel_off = window(rgb, depth, K, X_WC, np.array([3.0, 0, 0]), 16, 0.1)
    assert not off.any() and not rel_off.any()                  # far outside the image: nothing
    behind = window(rgb, depth, K, X_WC, np.array([0, 0, 2.0]), 16, 0.1)[0]
    assert not behind.any()
    edge = window(rgb, depth, K, X_WC, np.array([0.45, 0.0, 0.0]), 16, 0.1)[0]
    assert 0 < edge[6].mean() < 1                                # half out of the image: zero-padded


def test_the_model_gives_a_correction_and_a_rotation_even_without_depth():
    torch.manual_seed(0)
    net = FineNet(TINY)
    B = 3
    inputs = torch.rand(B, 1, CHANNELS, 8, 8)
    inputs[:, :, 6] = 1.0
    inputs[2] = 0.0                                             # no depth anywhere
    rel = torch.randn(B, 1, 3, 8, 8) * 0.05
    R = torch.eye(3).expand(B, 3, 3)
    out = net(inputs, rel, torch.tensor([0, 1, 2]), torch.rand(B, 2, 3, 32, 32), torch.tensor([1, 2, 1]), R)
    assert out["delta"].shape == (B, 3) and out["rotation"].shape == (B, 3, 3) and out["heat"].shape == (B, 1, 4, 4)
    assert torch.isfinite(out["delta"]).all()
    assert torch.allclose(out["heat"][:2].flatten(1).sum(-1), torch.ones(2)) and out["heat"][2].abs().sum() == 0
    # an untrained head: the rotation stays the coarse one, and without depth the point stays where it was
    assert torch.allclose(out["rotation"], R, atol=1e-5) and torch.equal(out["delta"][2], torch.zeros(3))
    assert (out["weights"][:2, 1] < 0.1).all()                  # it leans on staying until trained


def test_a_hand_camera_context_is_pooled_in_its_own_frame_and_conditions_the_stage(tiny):
    K, X_WC = _camera(64)
    rgb = np.zeros((64, 64, 3), np.uint8)
    rgb[:, 32:] = 255
    depth = np.full((64, 64), 250, np.uint16)
    depth[:16] = 0                                              # no depth in the top quarter
    x = context_map(rgb, depth, K, 16, 0.1)
    assert x.shape == (CHANNELS, 16, 16)
    assert np.allclose(x[:3, :, :8], 0) and np.allclose(x[:3, :, 8:], 1)
    assert np.allclose(x[6, :4], 0) and np.allclose(x[6, 4:], 1)
    assert np.allclose(x[5, 4:], 2.5) and np.allclose(x[3:6, :4], 0)   # 0.25 m along the optical axis, in units of 0.1 m
    assert x[3, 8, 15] > 0 > x[3, 8, 0]                        # x to the right in the camera's own frame
    with pytest.raises(ValueError, match="context"):
        FineConfig(cameras=("front",), context="wrist")
    config = FineConfig(cameras=("front",), size=32, window=8, dim=16, width=8, context="front")
    batches = FineBatches([FineCache(tiny / "fine")], config)
    inputs, _ = batches.get(np.array([0, 1]), np.random.default_rng(0), augment=True)
    assert inputs["context"].shape == (2, CHANNELS, 8, 8)
    torch.manual_seed(0)
    net = FineNet(config)
    for p in net.head[-1].parameters():
        p.data.normal_(0, 0.5)
    a = net(**inputs)["delta"]
    inputs["context"] = torch.rand_like(inputs["context"])
    assert not torch.allclose(a, net(**inputs)["delta"])        # the context changes the correction
    with pytest.raises(ValueError, match="context map"):
        net(**{k: v for k, v in inputs.items() if k != "context"})
    assert "context" not in FineBatches([FineCache(tiny / "fine")], TINY).get(np.array([0]), np.random.default_rng(0))[0]


def test_a_fine_cache_holds_each_first_keypoint_at_full_resolution(tiny):
    from grounding.train.cache import FrameCache
    from policy.model import actions
    cache = FineCache(tiny / "fine")
    frames = FrameCache(tiny / "frames")
    assert len(cache) == 2                                      # pick's first keypoint in each episode (lift is not refined)
    assert cache.arrays["rgb"].shape[1:] == (1, 32, 32, 3) and cache.size == 32
    assert {actions()[a] for a in cache.arrays["action"]} == {"pick"} and "pick" in FINE_ACTIONS and "lift" not in FINE_ACTIONS
    for m, kp in zip(cache.arrays["frame"], cache.arrays["keypoint"]):
        assert np.allclose(kp, frames.array("keypoint")[m])
        assert frames.array("progress")[m][0] == 0 and frames.array("is_keypoint")[m]
    with pytest.raises(DatasetError, match="no fine cache"):
        FineCache(tiny)


def test_a_tiny_stage_learns_to_correct_a_coarse_keypoint_and_resumes(tiny, tmp_path):
    config = FineConfig(cameras=("front",), size=32, window=16, dim=32, width=16, noise=0.02, rotation_noise_deg=10.0)
    from policy.train.fine import FineTrainConfig
    tc = FineTrainConfig(batch=8, lr=3e-3, eval_every=50, val_fraction=0.0)
    batches = FineBatches([FineCache(tiny / "fine")], config)
    idx = np.repeat(np.arange(len(batches)), 20)
    before = predict(FineNet(config), batches, idx, np.random.default_rng(1))
    train(str(tiny / "fine"), tmp_path / "run", 10, tc, config, progress=False, max_steps=300, threads=1)
    net, info = load_checkpoint(tmp_path / "run" / "last.safetensors")
    assert info["state"]["step"] == 300
    fine_cm, fine_deg, coarse_cm, coarse_deg = predict(net, batches, idx, np.random.default_rng(1))
    assert np.allclose(coarse_cm, before[2])
    assert np.median(fine_cm) < 0.6 * np.median(coarse_cm), (np.median(fine_cm), np.median(coarse_cm))
    assert np.median(fine_deg) < np.median(coarse_deg)
    train(str(tiny / "fine"), tmp_path / "run", 10, tc, config, progress=False, max_steps=320, threads=1)
    assert load_checkpoint(tmp_path / "run" / "last.safetensors")[1]["state"]["step"] == 320
    rows = (tmp_path / "run" / "log.csv").read_text().splitlines()
    assert rows[0].startswith("step,") and [r.split(",")[0] for r in rows[1:]] == ["50", "100", "150", "200", "250", "300"]

    # installed beside a (tiny, untrained) coarse policy: the card holds both's first-keypoint errors
    from policy.train.fine import install
    from policy.model import PolicyConfig
    from policy.train.trainer import initial_net
    from policy.model import save_checkpoint as save_policy
    torch.manual_seed(0)
    coarse = tmp_path / "policy.safetensors"
    save_policy(coarse, initial_net(PolicyConfig(encoder_config={"size": 16, "cameras": ["front"], "dim": 32,
                                                                 "layers": 1, "heads": 2, "patch": 8}, dim=32)))
    card = install(tmp_path / "run", str(tiny / "fine"), coarse, tmp_path / "ck" / "fine.safetensors", command="train it")
    assert (tmp_path / "ck" / "fine.safetensors").is_file() and card["command"] == "train it"
    saved = json.loads((tmp_path / "ck" / "fine.json").read_text())
    assert saved["steps"] == 320 and saved["config"]["window"] == 16
    first = saved["test_first_keypoint"]
    assert set(first) == {"pick", "all"} and first["all"]["n"] == 2 and first["all"]["coarse_cm"] > 0
    assert (tmp_path / "run" / "test" / "errors.png").stat().st_size > 1000
    # refining only some actions: the others keep the policy's keypoint
    card = install(tmp_path / "run", str(tiny / "fine"), coarse, tmp_path / "ck2" / "fine.safetensors",
                   only=("grasp",), why="a test")
    assert card["refines"] == ["grasp"] and load_checkpoint(tmp_path / "ck2" / "fine.safetensors")[0].config.actions == ("grasp",)
    assert card["test_first_keypoint"]["pick"]["fine_cm"] == card["test_first_keypoint"]["pick"]["coarse_cm"]
    assert main(["install", str(tmp_path / "run"), "--test", str(tiny / "fine"), "--policy", str(coarse),
                 "--to", str(tmp_path / "ck4" / "fine.safetensors"), "--only", "pick", "--command", "made so"]) == 0
    assert json.loads((tmp_path / "ck4" / "fine.json").read_text())["command"] == "made so"
    with pytest.raises(ValueError, match="subset"):
        install(tmp_path / "run", str(tiny / "fine"), coarse, tmp_path / "ck3" / "fine.safetensors", only=("turn-on",))
    # two passes: the stage refines again around its own point, offline as live
    card = install(tmp_path / "run", str(tiny / "fine"), coarse, tmp_path / "ck5" / "fine.safetensors", passes=2)
    assert card["config"]["passes"] == 2 and load_checkpoint(tmp_path / "ck5" / "fine.safetensors")[0].config.passes == 2
    once = predict(net, batches, idx[:8], np.random.default_rng(2))
    twice = predict(net, batches, idx[:8], np.random.default_rng(2), passes=2)
    assert np.allclose(once[2], twice[2]) and not np.allclose(once[0], twice[0])


def test_checkpoints_round_trip_and_bad_files_are_named(tmp_path):
    torch.manual_seed(1)
    net = FineNet(TINY).eval()
    for p in net.parameters():
        p.data.normal_(0, 0.1)
    path = tmp_path / "fine.safetensors"
    save_checkpoint(path, net)
    again, _ = load_checkpoint(path)
    assert again.config == TINY
    args = (torch.rand(2, 1, CHANNELS, 8, 8), torch.randn(2, 1, 3, 8, 8) * 0.05, torch.tensor([0, 3]),
            torch.rand(2, 2, 3, 32, 32), torch.tensor([1, 2]), torch.eye(3).expand(2, 3, 3))
    with torch.no_grad():
        a, b = net(*args), again(*args)
    assert torch.equal(a["delta"], b["delta"]) and torch.equal(a["rotation"], b["rotation"])
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"\x00garbage")
    with pytest.raises(CheckpointError, match="bad.safetensors"):
        load_checkpoint(bad)
    from safetensors.torch import save_file
    foreign = tmp_path / "policy.safetensors"
    save_file({"w": torch.zeros(1)}, str(foreign), metadata={"format": "tampil-policy"})
    with pytest.raises(CheckpointError, match="not a fine-stage checkpoint"):
        load_checkpoint(foreign)
    with pytest.raises(CheckpointError, match="no such"):
        load_checkpoint(tmp_path / "missing.safetensors")
    assert main(["evaluate", str(bad), "--policy", str(bad), "--data", str(tmp_path), "--out", str(tmp_path / "o")]) == 2


def test_the_learned_policy_refines_only_the_first_keypoint_of_an_action_it_knows(tiny, tiny_demos):
    from planner import Action
    from policy.learned import LearnedPolicy
    from policy.model import PolicyConfig
    from policy.train.trainer import initial_net
    from sim.dataset import EpisodeFile, episode_files
    from sim.keypoint import Keypoint

    class Recorder:
        def __init__(self):
            self.calls = []

        def corrects(self, action_name, step):
            return action_name == "pick" and step == 0

        def correct(self, observation, action_name, references, keypoint, step):
            self.calls.append((action_name, len(references)))
            return Keypoint(keypoint.position + [0.0, 0.0, 0.5], keypoint.quaternion, keypoint.gripper_open)

    torch.manual_seed(0)
    net = initial_net(PolicyConfig(encoder_config={"size": 16, "cameras": ["front"], "dim": 32, "layers": 1,
                                                   "heads": 2, "patch": 8}, dim=32))
    rec = Recorder()
    plain, refined = LearnedPolicy(net), LearnedPolicy(net, fine=rec)
    with EpisodeFile(episode_files(tiny_demos / "train")[0]) as ep:
        obs, refs = ep.observation(0), ep.references
    a = plain.predict(obs, Action("pick", "block1"), refs, 0)
    b = refined.predict(obs, Action("pick", "block1"), refs, 0)
    assert np.allclose(b.keypoint.position, a.keypoint.position + [0, 0, 0.5]) and b.done == a.done
    assert rec.calls == [("pick", 1)]
    for action, step in ((Action("pick", "block1"), 1), (Action("lift", "block1", "marker1"), 0)):
        x, y = plain.predict(obs, action, refs, step), refined.predict(obs, action, refs, step)
        assert np.allclose(x.keypoint.position, y.keypoint.position)
    assert len(rec.calls) == 1

    # the real stage on a live observation: a keypoint with the coarse gripper; another resolution is refused
    torch.manual_seed(3)
    stage = FineStage(FineNet(FineConfig(cameras=("front",), size=32, window=8, dim=16, width=8)))
    k = stage.correct(obs, "pick", [refs["block1"]], a.keypoint)
    assert k.gripper_open == a.keypoint.gripper_open and abs(np.linalg.norm(k.quaternion) - 1) < 1e-6
    # passes = 2 is the stage applied to its own output
    import dataclasses
    twice = FineNet(dataclasses.replace(stage.net.config, passes=2))
    twice.load_state_dict(stage.net.state_dict())
    k2 = FineStage(twice).correct(obs, "pick", [refs["block1"]], a.keypoint)
    again = stage.correct(obs, "pick", [refs["block1"]], k)
    assert np.allclose(k2.position, again.position, atol=1e-6) and np.allclose(k2.quaternion, again.quaternion, atol=1e-6)
    assert not np.allclose(k2.position, k.position)
    with pytest.raises(ValueError, match="passes"):
        FineConfig(passes=0)
    hand = FineStage(FineNet(FineConfig(cameras=("front",), size=32, window=8, dim=16, width=8, context="front")))
    assert np.isfinite(hand.correct(obs, "pick", [refs["block1"]], a.keypoint).position).all()
    with pytest.raises(ValueError, match="64 px"):
        FineStage(FineNet(FineConfig(cameras=("front",), size=64, window=8, dim=16, width=8))).correct(
            obs, "pick", [refs["block1"]], a.keypoint)


def test_cli_help_and_build_errors(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        main(["--help"])
    assert e.value.code == 0
    assert main(["build", str(tmp_path / "nothing"), "--out", str(tmp_path / "o")]) == 2
    assert "nothing" in capsys.readouterr().err
    assert json.dumps(FINE_ACTIONS)
    assert main(["build", str(tmp_path / "nothing"), "--out", str(tmp_path / "o"), "--actions", "lift,fly"]) == 2
    assert "unknown fly" in capsys.readouterr().err
    assert main(["train", str(tmp_path / "nothing"), "--out", str(tmp_path / "r"), "--actions", ""]) == 2
    assert "--actions" in capsys.readouterr().err


def test_the_committed_fine_stage_loads_and_matches_its_card():
    from pathlib import Path
    path = Path("policy/checkpoints/fine.safetensors")
    card = json.loads(path.with_suffix(".json").read_text())
    net, info = load_checkpoint(path)
    assert path.stat().st_size < 30e6 and list(net.config.actions) == card["refines"]
    assert set(card["refines"]) <= set(FINE_ACTIONS) and "slide-on" not in card["refines"]
    # (cards from before FineConfig.passes, .context and .steps lack them: one pass, no context, one step)
    assert {"passes": 1, "context": "", "steps": 1, "descents": [], **card["config"]} == json.loads(json.dumps(net.config.__dict__)) and info["train"] == card["train"]
    from common.checkpoints import verify
    assert verify(path) == card["sha256"]           # the card describes this very file
    assert list(net.config.descents) == card.get("refines_after_approach", [])

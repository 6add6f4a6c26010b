"""policy.dagger: the policy acts, the expert labels; episodes cache and train beside demonstrations."""

import numpy as np
import pytest

from grounding.train.cache import CacheConfig, ConcatCache, FrameCache, StackedArrays, build, open_caches
from policy.train.dagger import DaggerConfig, episode, main
from policy.executor import Prediction
from policy.train.trainer import policy_samples
from sim.dataset import EpisodeFile, write_episode
from sim.keypoint import Keypoint

SEED = 4_000_123


class Hover:
    """Always to the same pose above the table, never done: every action it takes fails."""
    needs_observation = True

    def __init__(self):
        self.steps = []

    def predict(self, observation, action, references, step):
        assert observation is not None and set(references) == set(action.args)
        self.steps.append(step)
        return Prediction(Keypoint([0.45, 0.0, 0.35], [0.0, 1.0, 0.0, 0.0], True), 0.0)


class DoneAtOnce(Hover):
    def predict(self, observation, action, references, step):
        super().predict(observation, action, references, step)
        return Prediction(Keypoint([0.45, 0.0, 0.35], [0.0, 1.0, 0.0, 0.0], True), 1.0)


@pytest.fixture(scope="module")
def episodes(tmp_path_factory):
    """pick_and_lift (pick block1: 4 expert keypoints, lift: 1) acted by Hover and by DoneAtOnce."""
    root = tmp_path_factory.mktemp("dagger")
    out = {}
    for name, policy in (("hover", Hover()), ("done", DoneAtOnce())):
        rec, summary = episode("pick_and_lift", SEED, policy, DaggerConfig())
        write_episode(root / name / "train" / "pick_and_lift" / "dagger_0000.h5", rec)
        out[name] = (rec, summary, policy)
    return root, out


def test_the_expert_labels_every_state_the_policy_reaches(episodes):
    root, out = episodes
    rec, summary, policy = out["hover"]
    assert not rec.success and summary["end"] in ("effects", "moved_other")
    assert policy.steps == [0, 1, 2, 3][:len(policy.steps)] and len(policy.steps) >= 1
    assert summary["actions"][0]["policy_steps"] == len(policy.steps) and summary["actions"][0]["expert_steps"] == 0
    assert len(rec.keypoints) == 4 and rec.keypoint_actions == [0, 0, 0, 0]       # the expert's pick
    assert [s.keypoint_index for s in rec.steps] == list(range(len(policy.steps)))
    assert rec.keypoints[2].gripper_open is False                                 # the expert's grasp is a label
    with EpisodeFile(root / "hover" / "train" / "pick_and_lift" / "dagger_0000.h5") as ep:
        assert not ep.success and len(ep) == len(rec.steps) and set(ep.cameras) == {"front", "left_shoulder",
                                                                                     "right_shoulder", "wrist"}


def test_a_policy_done_too_early_has_the_expert_finish_its_actions(episodes):
    _, out = episodes
    rec, summary, policy = out["done"]
    assert rec.success and summary["end"] == "plan" and policy.steps == [0, 0]     # asked once per action
    assert [a["policy_steps"] for a in summary["actions"]] == [0, 0]
    assert [a["expert_steps"] for a in summary["actions"]] == [4, 1]
    assert len(rec.steps) == 4 + 1 + 1                                           # + the arrival after the plan


def test_dagger_episodes_cache_and_concatenate_with_others(episodes):
    root, _ = episodes
    caches = [build(root / name / "train", root / f"cache-{name}", CacheConfig(size=16, cameras=("front",)),
                    progress=False) for name in ("hover", "done")]
    hover, done = (FrameCache(c) for c in caches)
    assert hover.episodes[0]["success"] is False and done.episodes[0]["success"] is True
    s = policy_samples(hover)
    assert not s.done.any() and len(s) == len(hover)          # every observation a keypoint sample, none done
    d = policy_samples(done)
    assert d.done.sum() == 2                                  # pick ends where lift starts; lift at the end
    both = open_caches(f"{caches[0]},{caches[1]}")
    assert isinstance(both, ConcatCache) and len(both) == len(hover) + len(done)
    assert np.array_equal(both.array("rgb")[len(hover):], done.array("rgb")[:])
    assert np.array_equal(both.state(len(hover)), done.state(0))
    assert both.episodes[1]["start"] == len(hover)
    b = policy_samples(both)
    assert len(b) == len(s) + len(d) and b.done.sum() == 2


def test_stacked_arrays_pad_their_trailing_axes():
    a, b = np.ones((2, 3)), np.full((3, 5), 2.0)
    st = StackedArrays([a, b])
    assert st.shape == (5, 5) and len(st) == 5
    got = st[np.array([4, 0])]
    assert np.array_equal(got[0], [2.0] * 5) and np.array_equal(got[1], [1, 1, 1, 0, 0])
    assert np.array_equal(st[1:3][:, :3], [[1, 1, 1], [2, 2, 2]]) and st[2, 4] == 2.0
    assert np.array_equal(st[np.array([4, 0]), :2], [[2, 2], [1, 1]])      # rows, then the trailing axes


def test_cli_refuses_bad_input(tmp_path, capsys):
    assert main([str(tmp_path / "nope.safetensors"), "--out", str(tmp_path / "o")]) == 2
    assert "nope.safetensors" in capsys.readouterr().err
    assert main([str(tmp_path / "nope.safetensors"), "--out", str(tmp_path / "o"), "--tasks", "fly"]) == 2
    assert "unknown fly" in capsys.readouterr().err
    with pytest.raises(ValueError, match="beta"):
        DaggerConfig(beta=2.0)

"""benchmarks/policy_steps.py: a policy's keypoint errors per action and step."""
import numpy as np
import torch

from grounding.data import CacheConfig, build
from policy.model import PolicyConfig
from policy.train import initial_net, save_checkpoint


def test_errors_per_action_and_step_of_a_tiny_policy(tiny_demos, tmp_path, load_script):
    steps = load_script("policy_steps")
    build(tiny_demos / "train", tmp_path / "cache", CacheConfig(size=16, cameras=("front",)), progress=False)
    torch.manual_seed(0)
    ck = tmp_path / "policy.safetensors"
    save_checkpoint(ck, initial_net(PolicyConfig(encoder_config={"size": 16, "cameras": ["front"], "dim": 32,
                                                                 "layers": 1, "heads": 2, "patch": 8}, dim=32)))
    errors = steps.step_errors(str(ck), str(tmp_path / "cache"))
    assert set(errors) == {("pick", 0), ("pick", 1), ("pick", 2), ("pick", 3), ("lift", 0)}
    assert all(e.shape == (2, 2) and np.isfinite(e).all() and (e >= 0).all() for e in errors.values())
    out = tmp_path / "steps.md"
    assert steps.main([str(ck), "--data", str(tmp_path / "cache"), "--actions", "pick", "--out", str(out)]) == 0
    text = out.read_text()
    assert "| pick | 3 | 2 |" in text and "lift" not in text
    assert steps.main([str(ck), "--data", str(tmp_path / "cache"), "--actions", "fly"]) == 2

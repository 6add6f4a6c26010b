"""benchmarks/locator_errors.py: where the policy's encoder and a whole-scene grounder put the arguments."""
import numpy as np
import torch

from grounding.data import CacheConfig, FrameCache, build
from grounding.pertamp import PerTAMP, PerTAMPConfig
from grounding.train import save_checkpoint as save_grounder
from policy.model import PolicyConfig
from policy.train import initial_net, policy_samples, save_checkpoint


def test_errors_per_action_and_argument_of_tiny_models(tiny_demos, tmp_path, load_script, capsys):
    script = load_script("locator_errors")
    build(tiny_demos / "train", tmp_path / "cache", CacheConfig(size=16, cameras=("front",)), progress=False)
    torch.manual_seed(0)
    ck, loc = tmp_path / "policy.safetensors", tmp_path / "grounder.safetensors"
    net = initial_net(PolicyConfig(encoder_config={"size": 16, "cameras": ["front"], "dim": 32, "layers": 1,
                                                   "heads": 2, "patch": 8}, dim=32))
    save_checkpoint(ck, net)
    grounder = PerTAMP(PerTAMPConfig(size=16, cameras=("front",), dim=32, latents=8, layers=1, heads=2, patch=8))
    save_grounder(loc, grounder, "pertamp")
    cache = FrameCache(tmp_path / "cache")
    table = script.errors(net.eval(), grounder.eval(), cache)
    s = policy_samples(cache)
    firsts = int(((s.step == 0) & ~s.done & (s.action == s.action[0])).sum())
    assert set(table) == {("pick", 0), ("lift", 0), ("lift", 1)}
    assert len(table["pick", 0]["policy"]) == firsts
    assert all(len(c["policy"]) == len(c["locator"]) and (np.asarray(c["locator"]) >= 0).all() for c in table.values())
    out = tmp_path / "errors.md"
    assert script.main([str(ck), "--locator", str(loc), "--data", str(tmp_path / "cache"), "--actions", "lift",
                        "--out", str(out)]) == 0
    rows = [r for r in out.read_text().splitlines() if r.startswith("| lift")]
    assert len(rows) == 2 and "pick" not in out.read_text()
    assert script.main([str(ck), "--locator", str(loc), "--data", str(tmp_path / "cache"), "--actions", "fly"]) == 2
    assert script.main([str(ck), "--locator", str(tmp_path / "none.safetensors"), "--data", str(tmp_path / "cache")]) == 2
    assert "none.safetensors" in capsys.readouterr().err

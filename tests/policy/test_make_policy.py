"""python -m policy.make_default: caches, training, dataset losses and installation in one command."""
import json

import pytest


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    from sim.generate import main as generate
    out = tmp_path_factory.mktemp("default") / "demos"
    assert generate(["--tasks", "pick_and_lift", "--episodes", "2", "--test-episodes", "1", "--samples", "0",
                     "--size", "32", "--no-progress", "--out", str(out)]) == 0
    return out


def test_one_command_makes_and_installs_a_policy_checkpoint(demos, tmp_path, monkeypatch, capsys):
    import torch
    import policy.make_default as make
    threads = torch.get_num_threads()
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(make, "CHECKPOINTS", tmp_path / "checkpoints")
    config = json.dumps({"encoder_config": {"size": 16, "cameras": ["front"], "dim": 32, "layers": 1, "heads": 2}})
    args = ["--data", str(demos), "--minutes", "0.03", "--size", "16", "--threads", "1", "--init-encoder", "none",
            "--config", config, "--trials", "0", "--install", "--no-progress"]
    try:
        assert make.main(args) == 0
    finally:
        torch.set_num_threads(threads)
    card = json.loads((tmp_path / "checkpoints" / "policy.json").read_text())
    assert card["steps"] >= 1 and "make_default" in card["command"] and card["closed_loop"] is None
    assert card["dataset_losses"] and all(v["loss"] >= 0 for v in card["dataset_losses"].values())
    from policy import load_policy
    assert load_policy(tmp_path / "checkpoints" / "policy.safetensors").net.size == 16
    capsys.readouterr()
    assert make.main(["--data", str(tmp_path / "nowhere")]) == 2
    assert "no such dataset directory" in capsys.readouterr().err

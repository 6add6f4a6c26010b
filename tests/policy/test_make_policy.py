"""python -m policy.train.make_default: caches, training, dataset losses and installation in one command."""
import json

import pytest


def test_one_command_makes_and_installs_a_policy_checkpoint(tiny_demos, tmp_path, monkeypatch, capsys):
    import torch
    import policy.train.make_default as make
    threads = torch.get_num_threads()
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(make, "CHECKPOINTS", tmp_path / "checkpoints")
    config = json.dumps({"encoder_config": {"size": 16, "cameras": ["front"], "dim": 32, "layers": 1, "heads": 2}})
    args = ["--data", str(tiny_demos), "--minutes", "0.03", "--size", "16", "--threads", "1", "--init-encoder", "none",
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


def test_fine_tuning_on_demonstrations_and_dagger_episodes_sums_the_budgets(tiny_demos, tmp_path, monkeypatch):
    import torch
    import policy.train.make_default as make
    from policy.train.dagger import DaggerConfig, episode
    from policy.executor import Prediction
    from sim.dataset import write_episode
    from sim.keypoint import Keypoint

    class DoneAtOnce:        # the expert finishes every action: a successful DAgger episode
        needs_observation = True

        def predict(self, observation, action, references, step):
            return Prediction(Keypoint([0.45, 0.0, 0.35], [0.0, 1.0, 0.0, 0.0], True), 1.0)

    rec, _ = episode("pick_and_lift", 4_000_321, DoneAtOnce(), DaggerConfig())
    write_episode(tmp_path / "dagger" / "train" / "pick_and_lift" / "dagger_0000.h5", rec)
    threads = torch.get_num_threads()
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(make, "CHECKPOINTS", tmp_path / "checkpoints")
    config = json.dumps({"encoder_config": {"size": 16, "cameras": ["front"], "dim": 32, "layers": 1, "heads": 2}})
    first = ["--data", str(tiny_demos), "--minutes", "0.02", "--size", "16", "--threads", "1", "--init-encoder", "none",
             "--config", config, "--trials", "0", "--install", "--no-progress", "--runs", "r1"]
    second = ["--data", str(tiny_demos), "--minutes", "0.02", "--size", "16", "--threads", "1", "--trials", "0",
              "--init", str(tmp_path / "checkpoints" / "policy.safetensors"), "--dagger", str(tmp_path / "dagger"),
              "--install", "--no-progress", "--runs", "r2"]
    try:
        assert make.main(first) == 0
        steps = json.loads((tmp_path / "checkpoints" / "policy.json").read_text())["steps"]
        assert make.main(second) == 0
    finally:
        torch.set_num_threads(threads)
    card = json.loads((tmp_path / "checkpoints" / "policy.json").read_text())
    assert card["minutes_total"] == pytest.approx(0.04) and card["steps_total"] == steps + card["steps"]
    assert card["init"].endswith("policy.safetensors") and card["init_encoder"] is None
    assert card["train_cache"].count(",") == 1 and "dagger-train-16-1" in card["train_cache"]
    assert make.main(second[:-2] + ["--config", config]) == 2          # --init takes its own config

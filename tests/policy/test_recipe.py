"""python -m policy.train.recipe: stages and DAgger rounds chained in one resumable command."""
import json

import pytest


def test_the_recipe_chains_stages_and_dagger_rounds_and_resumes(tiny_demos, tmp_path, monkeypatch, capsys):
    import torch
    import policy.train.make_default as make
    import policy.train.recipe as recipe
    threads = torch.get_num_threads()
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(make, "CHECKPOINTS", tmp_path / "checkpoints")
    config = json.dumps({"encoder_config": {"size": 16, "cameras": ["front"], "dim": 32, "layers": 1, "heads": 2}})
    args = ["--data", str(tiny_demos), "--runs", "runs/r", "--minutes", "0.02,0.02", "--dagger-episodes", "1",
            "--tasks", "pick_and_lift", "--workers", "1", "--size", "16", "--threads", "1", "--init-encoder", "none",
            "--config", config, "--install", "--no-progress"]
    try:
        assert recipe.main(args) == 0
        first = capsys.readouterr().out
        stage0 = json.loads(recipe.checkpoint(tmp_path / "runs/r", 0).with_suffix(".json").read_text())
        last = recipe.checkpoint(tmp_path / "runs/r", 1)
        mtime = last.stat().st_mtime_ns
        assert recipe.main(args) == 0                       # everything done: nothing runs again
    finally:
        torch.set_num_threads(threads)
    again = capsys.readouterr().out
    assert first.count("python -m policy.train.make_default") == 2 and first.count("python -m policy.train.dagger") == 1
    assert again.count("done: ") == 3 and "python -m" not in again.replace("python -m policy.train.recipe", "")
    assert last.stat().st_mtime_ns == mtime
    assert len(list((tmp_path / "data" / "r-dagger1" / "train" / "pick_and_lift").glob("*.h5"))) == 1
    card = json.loads((tmp_path / "checkpoints" / "policy.json").read_text())
    assert card["minutes_total"] == pytest.approx(0.04) and card["steps_total"] == stage0["steps"] + card["steps"]
    assert card["init"] == str(recipe.checkpoint(tmp_path / "runs/r", 0).relative_to(tmp_path))
    assert "r-dagger1-train-16-1" in card["train_cache"] and card["recipe"].startswith("python -m policy.train.recipe")
    from policy import load_policy
    assert load_policy(tmp_path / "checkpoints" / "policy.safetensors").net.size == 16


def test_bad_stage_minutes_are_a_clear_error(capsys):
    import policy.train.recipe as recipe
    assert recipe.main(["--minutes", "60,x"]) == 2
    assert "--minutes" in capsys.readouterr().err
    assert recipe.main(["--extend", '{"dim": 8}']) == 2
    assert "--extend" in capsys.readouterr().err


def test_the_last_stage_fine_tunes_into_the_extended_head():
    from pathlib import Path
    import policy.train.recipe as recipe
    plan = recipe.Recipe(minutes=(1.0, 1.0, 1.0), extend='{"pair_frame": true}')
    commands = [c for m, c, _ in recipe.steps(Path("runs/x"), "data/demos", plan, 64, False) if m == "policy.train.make_default"]
    assert ["--config" in c for c in commands] == [True, False, True]
    assert commands[2][commands[2].index("--config") + 1] == '{"pair_frame": true}' and "--init" in commands[2]

"""python -m grounding.train.make_default: caches, training, calibration, evaluation and installation in one command."""
import json
import shutil


def test_one_command_makes_and_installs_a_calibrated_checkpoint(tiny_demos, tmp_path, monkeypatch, capsys):
    import grounding.train.make_default as make
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(make, "CHECKPOINTS", tmp_path / "checkpoints")
    more = tmp_path / "more"                      # a second dataset (random compositions', say): trained on, scored apart
    shutil.copytree(tiny_demos, more)
    args = ["--data", f"{tiny_demos},{more}", "--minutes", "0.03", "--size", "16", "--threads", "1", "--install", "--as-default",
            "--hard", str(tiny_demos), "--no-progress"]
    stale = tmp_path / "checkpoints" / "grounder.head.safetensors"
    stale.parent.mkdir()
    stale.write_bytes(b"a head fitted to the grounder this install replaces")
    assert make.main(args) == 0
    assert not stale.exists()                     # load_grounder would refuse it: removed, to be fitted anew
    assert "fit a new one: python -m grounding.train.fit_head" in capsys.readouterr().out
    card = json.loads((tmp_path / "checkpoints" / "ootamp.json").read_text())
    assert card["steps"] >= 1 and 0.0 <= card["test"]["macro_f1"] <= 1.0 and "make_default" in card["command"]
    from grounding.models import load_checkpoint
    model, extra = load_checkpoint(tmp_path / "checkpoints" / "grounder.safetensors")
    assert "held-out episodes" in extra["calibrated_on"] and model.config.size == 16
    assert (tmp_path / "runs" / "ootamp" / "eval" / "metrics.md").is_file()
    assert (tmp_path / "runs" / "ootamp" / "eval-hard" / "metrics.md").is_file()
    assert 0.0 <= card["hard"]["macro_f1"] <= 1.0 and card["hard_cache"].endswith("-test-16-1")
    assert card["train_cache"].count(",") == 1 and "more-train-16-" in card["train_cache"]
    assert 0.0 <= card["tests"][str(more)]["macro_f1"] <= 1.0 and card["tests"][str(more)]["cache"].endswith("more-test-16-1")
    assert (tmp_path / "runs" / "ootamp" / "eval-more" / "metrics.md").is_file()
    # the same command again: the finished run is resumed without a step or a write, its scores kept
    run = tmp_path / "runs" / "ootamp"
    before = {p: p.stat().st_mtime_ns for p in [run / "last.safetensors", run / "eval" / "metrics.json",
                                                 run / "eval-more" / "metrics.json"]}
    capsys.readouterr()
    assert make.main(args) == 0
    assert {p: p.stat().st_mtime_ns for p in before} == before
    assert capsys.readouterr().out.count("scored after the last training step; kept") == 3
    capsys.readouterr()
    assert make.main(["--data", str(tmp_path / "nowhere")]) == 2
    assert "no such dataset directory" in capsys.readouterr().err

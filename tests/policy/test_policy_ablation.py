"""benchmarks/policy_ablation.py: rows train, score in closed loop, report, and are not rerun."""
import json

import torch


def test_rows_train_evaluate_report_and_resume(tiny_demos, load_script, tmp_path, capsys):
    ablation = load_script("policy_ablation")
    threads = torch.get_num_threads()
    config = json.dumps({"encoder_config": {"size": 16, "cameras": ["front"], "dim": 32, "layers": 1, "heads": 2}})
    args = ["--data", str(tiny_demos), "--out", str(tmp_path / "runs"), "--minutes", "0.02", "--trials", "1",
            "--actions", "lift", "--rows", "default,regress", "--init-encoder", "none", "--config", config,
            "--size", "16", "--caches", str(tmp_path / "c"), "--threads", "1", "--report", str(tmp_path / "a.md")]
    try:
        assert ablation.main(args) == 0
    finally:
        torch.set_num_threads(threads)
    row = json.loads((tmp_path / "runs" / "regress" / "row.json").read_text())
    assert set(row["success"]) == {"lift"} and row["steps"] >= 1 and row["val"]["translation_m"] >= 0
    from policy.model import load_checkpoint
    net, _ = load_checkpoint(tmp_path / "runs" / "regress" / "last.safetensors")
    assert net.config.translation == "regress"
    table = (tmp_path / "a.md").read_text()
    assert "| default |" in table and "| regress |" in table and "policy_ablation.py" in table
    stamp = (tmp_path / "runs" / "default" / "row.json").stat().st_mtime_ns
    assert ablation.main(args) == 0                       # finished rows are read back
    assert (tmp_path / "runs" / "default" / "row.json").stat().st_mtime_ns == stamp
    capsys.readouterr()
    assert ablation.main(args[:-2] + ["--rows", "dagger"]) == 2      # the dagger row needs --dagger
    assert "--dagger" in capsys.readouterr().err
    assert ablation.main(["--data", str(tiny_demos), "--out", str(tmp_path / "x"), "--rows", "nope"]) == 2

"""The ablation script: rows train and score on a tiny dataset, finished rows are skipped."""
import json



def test_rows_train_score_report_and_resume(tiny_demos, load_script, tmp_path, capsys):
    ablation = load_script("grounding_ablation")
    args = ["--data", str(tiny_demos), "--out", str(tmp_path / "runs"), "--minutes", "0.02", "--threads", "1",
            "--rows", "ootamp,calibrated", "--report", str(tmp_path / "ablation.md"), "--caches", str(tmp_path / "c"),
            "--hard", str(tiny_demos)]
    assert ablation.main(args) == 0
    m = json.loads((tmp_path / "runs" / "ootamp" / "metrics.json").read_text())
    assert 0.0 <= m["macro_f1"] <= 1.0 and m["steps"] >= 1 and set(m["per_predicate"]) >= {"left", "on"}
    assert 0.0 <= m["hard_macro_f1"] <= 1.0 and (tmp_path / "c").is_dir()
    table = (tmp_path / "ablation.md").read_text()
    assert "| ootamp |" in table and "| calibrated |" in table and "grounding_ablation.py" in table
    stamp = (tmp_path / "runs" / "ootamp" / "metrics.json").stat().st_mtime_ns
    assert ablation.main(args) == 0       # finished rows are read back, not retrained
    assert (tmp_path / "runs" / "ootamp" / "metrics.json").stat().st_mtime_ns == stamp
    assert ablation.main(["--data", str(tiny_demos), "--out", str(tmp_path / "runs"), "--rows", "nope"]) == 2
    assert "unknown row nope" in capsys.readouterr().err


def test_a_step_budget_trains_every_row_that_many_steps(tiny_demos, load_script, tmp_path):
    ablation = load_script("grounding_ablation")
    args = ["--data", str(tiny_demos), "--out", str(tmp_path / "runs"), "--steps", "3", "--minutes", "5",
            "--threads", "1", "--rows", "ootamp,natural", "--caches", str(tmp_path / "c"), "--report", str(tmp_path / "a.md")]
    assert ablation.main(args) == 0
    for row in ("ootamp", "natural"):
        assert json.loads((tmp_path / "runs" / row / "metrics.json").read_text())["steps"] == 3
    assert "3 training steps a row" in (tmp_path / "a.md").read_text()

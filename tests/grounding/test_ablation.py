"""The ablation script: rows train and score on a tiny dataset, finished rows are skipped."""
import importlib.util
import json
import sys
from pathlib import Path

import pytest


def _script():
    path = Path(__file__).resolve().parents[2] / "benchmarks" / "grounding_ablation.py"
    spec = importlib.util.spec_from_file_location("grounding_ablation", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module        # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    from sim.generate import main as generate
    out = tmp_path_factory.mktemp("ablation") / "demos"
    assert generate(["--tasks", "pick_and_lift", "--episodes", "1", "--test-episodes", "1", "--samples", "0",
                     "--size", "32", "--no-progress", "--out", str(out)]) == 0
    return out


def test_rows_train_score_report_and_resume(demos, tmp_path, capsys):
    ablation = _script()
    args = ["--data", str(demos), "--out", str(tmp_path / "runs"), "--minutes", "0.02", "--threads", "1",
            "--rows", "ootamp,calibrated", "--report", str(tmp_path / "ablation.md"), "--caches", str(tmp_path / "c"),
            "--hard", str(demos)]
    assert ablation.main(args) == 0
    m = json.loads((tmp_path / "runs" / "ootamp" / "metrics.json").read_text())
    assert 0.0 <= m["macro_f1"] <= 1.0 and m["steps"] >= 1 and set(m["per_predicate"]) >= {"left", "on"}
    assert 0.0 <= m["hard_macro_f1"] <= 1.0 and (tmp_path / "c").is_dir()
    table = (tmp_path / "ablation.md").read_text()
    assert "| ootamp |" in table and "| calibrated |" in table and "grounding_ablation.py" in table
    stamp = (tmp_path / "runs" / "ootamp" / "metrics.json").stat().st_mtime_ns
    assert ablation.main(args) == 0       # finished rows are read back, not retrained
    assert (tmp_path / "runs" / "ootamp" / "metrics.json").stat().st_mtime_ns == stamp
    assert ablation.main(["--data", str(demos), "--out", str(tmp_path / "runs"), "--rows", "nope"]) == 2
    assert "unknown row nope" in capsys.readouterr().err

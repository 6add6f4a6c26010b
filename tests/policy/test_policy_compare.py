"""benchmarks/policy_compare.py: evaluations side by side, totals right, mismatched seeds refused."""
import json


def _results(path, seed_base, per):
    path.mkdir(parents=True)
    rates = {a: k / n for a, (k, n) in per.items()}
    data = {"seed_base": seed_base, "checkpoint": str(path / "x.safetensors"), "checkpoint_sha256_16": "ab" * 8,
            "refine": 0, "success": rates, "mean_success": sum(rates.values()) / len(rates),
            "per_action": {a: {"successes": k, "trials": n, "rate": k / n} for a, (k, n) in per.items()}}
    (path / "results.json").write_text(json.dumps(data))


def test_two_runs_side_by_side_with_totals_and_a_plot(load_script, tmp_path, capsys):
    compare = load_script("policy_compare")
    _results(tmp_path / "a", 5, {"pick": (9, 10), "grasp": (4, 10)})
    _results(tmp_path / "b", 5, {"pick": (10, 10), "grasp": (7, 10)})
    for run in ("a", "b"):                       # an action of the tasks that no trial ran
        data = json.loads((tmp_path / run / "results.json").read_text())
        data["per_action"]["sweep"] = {"successes": 0, "trials": 0, "rate": None}
        (tmp_path / run / "results.json").write_text(json.dumps(data))
    out = tmp_path / "c.md"
    args = ["--run", f"old={tmp_path / 'a'}", "--run", f"new={tmp_path / 'b'}", "--out", str(out),
            "--png", str(tmp_path / "c.png"), "--note", "Made by two runs."]
    assert compare.main(args) == 0
    text = out.read_text()
    assert "| pick | 9/10 | 10/10 |" in text and "| grasp | 4/10 | 7/10 |" in text
    assert "**13/20** (65.0% mean)" in text and "**17/20** (85.0% mean)" in text
    assert text.index("| pick |") < text.index("| grasp |")          # policy.evaluate's action order
    assert "| sweep |" not in text                                      # no run tried it
    assert "Made by two runs." in text and "--note 'Made by two runs.'" in text
    assert (tmp_path / "c.png").stat().st_size > 1000


def test_runs_on_other_seeds_or_missing_results_are_refused(load_script, tmp_path, capsys):
    compare = load_script("policy_compare")
    _results(tmp_path / "a", 5, {"pick": (9, 10)})
    _results(tmp_path / "b", 6, {"pick": (9, 10)})
    assert compare.main(["--run", f"a={tmp_path / 'a'}", "--run", f"b={tmp_path / 'b'}", "--out", str(tmp_path / "o.md")]) == 2
    assert "seed bases" in capsys.readouterr().err
    assert compare.main(["--run", f"a={tmp_path / 'nope'}", "--out", str(tmp_path / "o.md")]) == 2
    assert "results.json" in capsys.readouterr().err
    assert compare.main(["--run", "nolabel", "--out", str(tmp_path / "o.md")]) == 2


def test_first_n_recounts_each_run_over_its_first_trials(load_script, tmp_path, capsys):
    compare = load_script("policy_compare")
    _results(tmp_path / "a", 5, {"pick": (2, 4)})
    (tmp_path / "a" / "trials" / "pick").mkdir(parents=True)
    for i, (status, ok) in enumerate([("ok", True), ("ok", False), ("prefix_failed", False), ("ok", True)]):
        (tmp_path / "a" / "trials" / "pick" / f"{i:04d}.json").write_text(json.dumps({"status": status, "success": ok}))
    out = tmp_path / "o.md"
    assert compare.main(["--run", f"a={tmp_path / 'a'}", "--out", str(out), "--first", "3"]) == 0
    assert "| pick | 1/2 |" in out.read_text()                         # trial 2 never reached the policy
    assert compare.main(["--run", f"a={tmp_path / 'a'}", "--out", str(out), "--first", "6"]) == 2
    assert "fewer than --first 6" in capsys.readouterr().err


def test_one_checkpoints_runs_of_other_actions_join_with_plus(load_script, tmp_path, capsys):
    compare = load_script("policy_compare")
    _results(tmp_path / "a1", 5, {"pick": (9, 10)})
    _results(tmp_path / "a2", 5, {"grasp": (5, 10)})
    _results(tmp_path / "b", 5, {"pick": (10, 10), "grasp": (6, 10)})
    out = tmp_path / "o.md"
    assert compare.main(["--run", f"a={tmp_path / 'a1'}+{tmp_path / 'a2'}", "--run", f"b={tmp_path / 'b'}",
                         "--out", str(out)]) == 0
    text = out.read_text()
    assert "| pick | 9/10 | 10/10 |" in text and "| grasp | 5/10 | 6/10 |" in text
    assert "**14/20** (70.0% mean)" in text
    # the same action in two parts, or parts of another checkpoint, are refused
    assert compare.main(["--run", f"a={tmp_path / 'a1'}+{tmp_path / 'a1'}", "--out", str(out)]) == 2
    assert "more than one part" in capsys.readouterr().err
    data = json.loads((tmp_path / "a2" / "results.json").read_text())
    data["checkpoint_sha256_16"] = "cd" * 8
    (tmp_path / "a2" / "results.json").write_text(json.dumps(data))
    assert compare.main(["--run", f"a={tmp_path / 'a1'}+{tmp_path / 'a2'}", "--out", str(out)]) == 2
    assert "other checkpoints" in capsys.readouterr().err


def test_a_runs_locator_refinement_is_named(load_script):
    compare = load_script("policy_compare")
    base = {"executor": {}, "locator": "g.safetensors"}
    assert "its positions refined for slide-on" in compare.options({**base, "locator_refine": ["slide-on"]})
    assert "refined for every action" in compare.options({**base, "locator_refine": True})
    assert "refined" not in compare.options(base)

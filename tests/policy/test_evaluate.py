"""python -m policy.evaluate: closed-loop success per action (expert and scripted policies only)."""
import json

import pytest

from planner import Atom, load_domain
from policy.evaluate import cli, trials
from common.seeds import CLOSED_LOOP_TEST as SEED_BASE, VALIDATION
from policy.evaluate.trials import ACTIONS, action_tasks, attempt
from policy.evaluate.cli import main
from policy.executor import Prediction


def test_the_expert_picks_in_stack_blocks_and_the_reports_are_written(tmp_path, capsys, monkeypatch):
    out = tmp_path / "eval"
    args = ["expert", "--actions", "pick", "--trials", "1", "--tasks", "stack_blocks", "--out", str(out),
            "--no-progress", "--json", str(tmp_path / "copy.json")]
    assert main(args) == 0
    results = json.loads((out / "results.json").read_text())
    assert results["success"] == {"pick": 1.0} and results["mean_success"] == 1.0
    assert results["checkpoint"] == "expert" and results["command"].startswith("python -m policy.evaluate expert")
    (trial,) = results["trials"]
    assert trial["task"] == "stack_blocks" and trial["seed"] == VALIDATION and trial["action"] == "(pick block2)"
    assert results["range"] == "validation"   # the default range
    assert trial["success"] and trial["keypoints"] == 4 and trial["wall_seconds"] > 0
    assert json.loads((tmp_path / "copy.json").read_text())["success"] == {"pick": 1.0}
    md = (out / "results.md").read_text()
    assert "| pick | stack_blocks | 1 / 1 | 100% |" in md and "1/10" in md and "≤4/10" in md
    assert "| put-on | stack_blocks | not run |" in md and "| pour | not used |" in md   # --tasks stack_blocks
    assert (out / "success.png").stat().st_size > 1000
    assert (out / "recordings" / "pick" / "success.html").stat().st_size > 1000
    # the run's page: a row per trial, its detail (loaded on demand) linking the recording relatively
    import re
    from urllib.parse import unquote
    html = (out / "index.html").read_text()
    rows = json.loads(re.search(r'<script id="data" type="application/json">(.*?)</script>', html, re.S).group(1))["rows"]
    assert [(r["action"], r["outcome"], r["keypoints"], r["recorded"]) for r in rows] == [("pick", "success", 4, "yes")]
    detail = (out / unquote(rows[0]["detail"])).read_text()
    assert '"src": "recordings/pick/success.html"' in detail and "(pick block2)" in detail
    (run,) = [json.loads(line) for line in (out / "runs.jsonl").read_text().splitlines()]
    assert run["command"] == results["command"] and run["checkpoints"] == []     # the expert loads none

    # a rerun finds the trial done and runs nothing
    monkeypatch.setattr(cli, "run_trial", lambda job: pytest.fail(f"ran {job}"))
    capsys.readouterr()
    assert main(args) == 0
    assert "0 trials to run (1 already done)" in capsys.readouterr().out
    # another checkpoint into the same directory is refused, and so are other executor options
    assert main(["expert", "--seed-base", "5500000"] + args[1:]) == 2
    assert "seed_base" in capsys.readouterr().err
    assert main(args + ["--range", "test"]) == 2     # another range into the same directory
    assert "holds trials of the validation range" in capsys.readouterr().err
    assert main(args + ["--look-again", "2"]) == 2
    assert "executor" in capsys.readouterr().err
    assert main(args + ["--look-again-actions", "all"]) == 2
    assert "executor" in capsys.readouterr().err
    assert main(args + ["--retry-actions", "none"]) == 2
    assert "executor" in capsys.readouterr().err
    # a run made when a default was another (every field is recorded) is refused as well
    config = json.loads((out / "config.json").read_text())
    (out / "config.json").write_text(json.dumps({**config, "executor_all": {**config["executor_all"], "look_again": 0}}))
    assert main(args) == 2
    assert "executor_all" in capsys.readouterr().err
    # the same executor asked for by other flags since a default changed resumes (lift alone looked again then)
    (out / "config.json").write_text(json.dumps({**config, "executor": {},
                                                 "executor_all": {**config["executor_all"], "look_again_actions": ["lift"]}}))
    assert main(args + ["--look-again-actions", "lift"]) == 0


class DoneAtOnce:
    needs_observation = False

    def predict(self, observation, action, references, step):
        from sim.keypoint import Keypoint
        assert step == 0
        return Prediction(Keypoint([0.4, 0.0, 0.3], [0.0, 1.0, 0.0, 0.0], True), 1.0)


def test_a_policy_that_says_done_at_once_fails_the_action():
    result, world = attempt("stack_blocks", "pick", SEED_BASE, DoneAtOnce())
    assert result["success"] is False and result["completed"] and result["cause"] == "effects"
    assert result["keypoints"] == 0 and "(holding block2)" in result["missing"]
    from sim.predicates import true_atoms
    with world.privileged("scorer"):
        assert Atom("holding", "block2") not in true_atoms(world.snapshot())


def test_the_action_table_covers_every_action_the_tasks_plan():
    from sim.tasks import get_task, plan_for, settled_world, task_names
    assert set(ACTIONS) == {s.name for s in load_domain("tabletop").schemas}
    table = action_tasks(task_names())
    assert set(table) == set(ACTIONS) and all(table.values())   # the eleven tasks use all fourteen
    for name in task_names():
        task = get_task(name)
        scene = task.scene(SEED_BASE + 7)
        for a in plan_for(task, scene, settled_world(scene).snapshot()):
            assert name in table[a.name], (name, a)


def test_bad_arguments_exit_2_with_a_message(tmp_path, capsys):
    assert main(["expert", "--actions", "pick,fly", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "--actions" in err and "fly" in err and "Traceback" not in err
    assert main([str(tmp_path / "missing.safetensors"), "--out", str(tmp_path)]) == 2
    assert "missing.safetensors" in capsys.readouterr().err
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"not a checkpoint")
    assert main([str(bad), "--out", str(tmp_path)]) == 2
    assert "bad.safetensors" in capsys.readouterr().err
    assert main(["expert", "--fine", str(bad), "--out", str(tmp_path)]) == 2
    assert "--fine" in capsys.readouterr().err
    assert main(["policy/checkpoints/policy.safetensors", "--fine", str(tmp_path / "nofine.safetensors"),
                 "--out", str(tmp_path)]) == 2
    assert "nofine.safetensors" in capsys.readouterr().err
    assert main(["policy/checkpoints/policy.safetensors", "--fine", str(bad), "--out", str(tmp_path)]) == 2
    assert "bad.safetensors" in capsys.readouterr().err
    assert main(["expert", "--locator", "grounding/checkpoints/grounder.safetensors", "--out", str(tmp_path)]) == 2
    assert "--locator" in capsys.readouterr().err
    assert main(["policy/checkpoints/policy.safetensors", "--refine-locator", "--out", str(tmp_path)]) == 2
    assert "--refine-locator" in capsys.readouterr().err
    assert main(["policy/checkpoints/policy.safetensors", "--locator", "grounding/checkpoints/grounder.safetensors",
                 "--refine-locator", "pick,fly", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "--refine-locator" in err and "fly" in err
    assert main(["expert", "--look-again-actions", "lift,fly", "--out", str(tmp_path)]) == 2
    assert "--look-again-actions" in capsys.readouterr().err
    assert main(["expert", "--retry-actions", "slide-on,fly", "--out", str(tmp_path)]) == 2
    assert "--retry-actions" in capsys.readouterr().err
    assert main(["expert", "--retries", "-1", "--out", str(tmp_path)]) == 2
    assert "--retries" in capsys.readouterr().err
    assert main(["expert", "--locator-stand", "-0.01", "--out", str(tmp_path)]) == 2
    assert "--locator-stand" in capsys.readouterr().err
    assert main(["policy/checkpoints/policy.safetensors", "--locator", str(tmp_path / "noloc.safetensors"),
                 "--out", str(tmp_path)]) == 2
    assert "noloc.safetensors" in capsys.readouterr().err
    assert main(["policy/checkpoints/policy.safetensors", "--locator", str(bad), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "--locator" in err and "bad.safetensors" in err


def test_seed_ranges_are_checked_and_an_out_keeps_one_range(tmp_path, capsys):
    from common.seeds import TRIAL_FIT
    assert cli.seed_range(None, None, 20, 5) == (VALIDATION, "validation")       # the default
    assert cli.seed_range("test", None, 20, 5) == (SEED_BASE, "test")
    assert cli.seed_range("fit", None, 20, 5) == (TRIAL_FIT, "fit")
    assert cli.seed_range(None, SEED_BASE + 500, 20, 5) == (SEED_BASE + 500, "test")
    for split, base, attempts, says in ((None, 6_000_000, 5, "none of the ranges"),     # the tolerance range
                                        (None, SEED_BASE + 900_000, 5, "mix ranges"),   # retries run into fit
                                        ("validation", SEED_BASE, 5, "lies in the test range")):
        with pytest.raises(trials.BadInput, match=says):
            cli.seed_range(split, base, 20, attempts)
    assert main(["expert", "--seed-base", "6000000", "--out", str(tmp_path / "a")]) == 2
    err = capsys.readouterr().err
    assert "none of the ranges" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "a" / "config.json").exists()
    # an OUT configured before ranges were recorded: its range is its seed base's
    out = tmp_path / "old"
    out.mkdir()
    (out / "config.json").write_text(json.dumps({"seed_base": SEED_BASE, "checkpoint_id": "expert"}))
    with pytest.raises(trials.BadInput, match="holds trials of the test range"):
        cli.prepare(out, "expert", VALIDATION, ["stack_blocks"], 2)


def test_a_failed_expert_prefix_is_retried_with_the_next_seed_and_counted_apart(tmp_path, monkeypatch):
    from policy.evaluate.trials import RETRY_STRIDE, PrefixFailure, run_trial
    from policy.evaluate.report import summarise
    real = attempt

    def flaky(task, action, seed, checkpoint, **kwargs):
        if seed == SEED_BASE:
            raise PrefixFailure("expert_slipped", "expert prefix (pick block2): slipped")
        return real(task, action, seed, checkpoint, **kwargs)

    monkeypatch.setattr(trials, "attempt", flaky)
    job = {"action": "pick", "trial": 0, "task": "stack_blocks", "seed_base": SEED_BASE, "max_attempts": 2,
           "checkpoint": "expert", "path": str(tmp_path / "0.json"), "recordings": None}
    r = run_trial(job)
    assert r["status"] == "ok" and r["success"] and r["seed"] == SEED_BASE + RETRY_STRIDE and r["attempt"] == 1
    assert [f["cause"] for f in r["prefix_failures"]] == ["expert_slipped"]
    assert json.loads((tmp_path / "0.json").read_text())["seed"] == r["seed"]
    monkeypatch.setattr(trials, "attempt", lambda *a, **k: (_ for _ in ()).throw(PrefixFailure("no_plan", "x")))
    never = run_trial({**job, "trial": 1, "path": str(tmp_path / "1.json")})
    assert never["status"] == "prefix_failed" and len(never["prefix_failures"]) == 2
    s = summarise([r, never])
    assert (s["trials"], s["successes"], s["prefix_failed_trials"]) == (1, 1, 1)
    assert s["prefix_failures"] == {"expert_slipped": 1, "no_plan": 2}


@pytest.mark.parametrize("task, action", [("stack_blocks", "pick"), ("sweep_to_dustpan", "sweep"), ("open_drawer", "open-drawer")])
def test_the_expert_policy_through_the_executor_succeeds(task, action):
    """The executor moves as the expert does (a transit to the first keypoint, straight lines after):
    with moves chosen by distance, a sweep's lowering of the broom was refused as a collision."""
    result, _ = attempt(task, action, SEED_BASE, "expert")
    assert result["success"], result


def test_the_locator_refines_slide_on_by_default_and_what_refine_locator_names():
    from policy.evaluate.trials import BadInput, refinement
    from policy.evaluate.cli import locator_refinement
    assert locator_refinement(None, "g.safetensors") == ["slide-on"]      # policy.learned.REFINED_ACTIONS
    assert locator_refinement(None, None) is False                       # no locator: nothing to refine
    assert locator_refinement("all", "g.safetensors") is True
    assert locator_refinement("none", None) is False
    assert locator_refinement("pick,slide-on", "g.safetensors") == ["pick", "slide-on"]
    with pytest.raises(BadInput, match="--locator"):
        locator_refinement("pick", None)
    # a run's setting as load_policy's arguments (True: every action)
    assert refinement(False) == {"refine": None} and refinement(None) == {"refine": None}
    from grounding.refine import RefineConfig
    assert refinement(True) == {"refine": RefineConfig(), "refine_actions": None}
    assert refinement(["slide-on"], 0.01) == {"refine": RefineConfig(stand=0.01), "refine_actions": ("slide-on",)}


def test_a_runs_configuration_keeps_how_high_a_standing_kind_must_rise(tmp_path):
    """Kept where it is asked (> 0), so a run from before it existed (none) resumes only without it."""
    from policy.evaluate.trials import BadInput, default_stand
    from policy.evaluate.report import executor_text
    from policy.evaluate.cli import prepare, write_config
    from grounding.refine import RISE
    GROUNDER = "grounding/checkpoints/grounder.safetensors"
    assert default_stand() == RISE > 0
    config = prepare(tmp_path, "expert", SEED_BASE, ["slide_block_to_target"], 2, locator=GROUNDER,
                     locator_refine=["slide-on"], locator_stand=RISE)
    assert config["locator_stand"] == RISE
    write_config(tmp_path, {k: v for k, v in config.items() if k != "locator_stand"})     # an older run
    with pytest.raises(BadInput, match="locator_stand"):
        prepare(tmp_path, "expert", SEED_BASE, ["slide_block_to_target"], 2, locator=GROUNDER,
                locator_refine=["slide-on"], locator_stand=RISE)
    assert "locator_stand" not in prepare(tmp_path, "expert", SEED_BASE, ["slide_block_to_target"], 2,
                                          locator=GROUNDER, locator_refine=["slide-on"], locator_stand=0.0)
    text = executor_text({"executor": {}, "locator": "g.safetensors", "locator_refine": ["slide-on"], "locator_stand": 0.01})
    assert "rises 0.01 m above the table" in text


def test_the_report_names_the_retry_only_with_a_grounder_to_judge():
    from policy.evaluate.report import executor_text
    with_grounder = executor_text({"executor": {}, "locator": "g.safetensors"})
    assert "slide-on was done, the grounder `g.safetensors` judged" in with_grounder
    assert "judged" not in executor_text({"executor": {}})
    assert "judged" not in executor_text({"executor": {"retries": 0}, "locator": "g.safetensors"})
    assert "every action was done" in executor_text({"executor": {"retry_actions": None}, "locator": "g.safetensors"})

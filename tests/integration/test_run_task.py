"""The main job, `python -m integration.run_task`: episodes in physics, what they leave, exit codes."""
import json
import subprocess
import sys
from pathlib import Path

import pytest

from integration.artifacts import read_log
from integration.run_task import DEFAULT_TASK, main

REPO = Path(__file__).resolve().parents[2]


ORACLE = ("--grounding", "oracle", "--policy", "expert")      # the privileged reference modes


def run(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "integration.run_task", *args], capture_output=True, text=True,
                          cwd=REPO, timeout=timeout)


def test_default_run_as_a_fresh_user_would():
    out = run()
    assert out.returncode == 0, out.stdout + out.stderr
    lines = out.stdout.splitlines()
    assert lines[0].startswith(f"task: {DEFAULT_TASK}")
    assert "grounding: learned" in lines[0] and "policy: learned" in lines[0]     # the system itself, by default
    steps = [l for l in lines if l.split(".")[0].isdigit()]
    assert len(steps) >= 4                                  # a default task of at least four actions
    assert any(l.strip().startswith("plan (") for l in lines)
    assert lines[-1].startswith("success:")
    assert "Allocating contexts" not in out.stdout + out.stderr   # quiet by default


def test_episode_leaves_log_and_storyboard(tmp_path, capsys):
    assert main(["--task", "turn_tap", "--seed", "1", "--out", str(tmp_path), *ORACLE]) == 0
    events = read_log(tmp_path / "log.jsonl")
    kinds = [e["event"] for e in events]
    assert kinds[0] == "start" and kinds[-1] == "end"
    assert kinds.count("action") == 2 and kinds.count("outcome") == 2
    groundings = [e for e in events if e["event"] == "grounding"]
    assert len(groundings) == 3
    assert all(set(g["probabilities"].values()) <= {0.0, 1.0} for g in groundings)   # the oracle's
    assert "(open tap1)" in groundings[-1]["true"] and "(open tap1)" not in groundings[0]["true"]
    plan = next(e for e in events if e["event"] == "plan")
    assert plan["plan"] == ["(grasp tap1)", "(turn-on tap1)"] and plan["planner"] == "optimal"
    assert events[-1]["success"] and not events[-1]["false_success"]
    from PIL import Image
    with Image.open(tmp_path / "storyboard.png") as im:
        assert im.size[0] > 300 and im.size[1] > 100


def test_disturbance_is_noticed_and_the_replanned_episode_succeeds(tmp_path, capsys):
    code = main(["--task", "pick_and_lift", "--seed", "3", "--disturb", "after=1", "--out", str(tmp_path), "--json", *ORACLE])
    result = json.loads(capsys.readouterr().out)
    assert code == 0 and result["success"], result
    events = read_log(tmp_path / "log.jsonl")
    kinds = [e["event"] for e in events]
    d = kinds.index("disturbance")
    assert "took block1 from the hand" in events[d]["what"]
    assert "replan" in kinds[d:]
    assert result["replans"] == 1 and result["actions"] == 3   # pick, (dropped) pick again, lift


def test_unreachable_goal_is_a_clear_no_plan_failure(capsys):
    code = main(["--kinds", "block,block", "--goal", "(and (on block1 block2) (on block2 block1))", *ORACLE])
    out = capsys.readouterr().out
    assert code == 1
    assert out.splitlines()[-1].startswith("failure: no plan")


@pytest.mark.parametrize("args, message", [
    (["--kinds", "block,blok", "--goal", "(on block1 block2)"], "unknown kind 'blok'"),
    (["--kinds", "block,block", "--goal", "(on block1 block3)"], "unknown object 'block3'"),
    (["--kinds", "block,block", "--goal", "(and (on block1 block2) (onn block1 block2))"], "undeclared predicate 'onn'"),
    (["--kinds", "block,block", "--goal", "on block1 block2"], "expected a PDDL condition"),
    (["--task", "stack_blokcs"], "unknown task 'stack_blokcs'"),
    (["--scene", "no/such/scene.yaml", "--goal", "(free)"], "no such file"),
    (["--disturb", "before=2"], "after=K"),
    (["--grounding", "learned", "--grounding-checkpoint", "no/such.safetensors"], "no checkpoint at no/such.safetensors"),
    (["--policy", "learned", "--policy-checkpoint", "no/such.safetensors"], "no checkpoint at no/such.safetensors"),
    (["--policy", "learned", "--fine-checkpoint", "no/such.safetensors"], "--fine-checkpoint no/such.safetensors"),
    (["--policy", "learned", "--locator-checkpoint", "no/such.safetensors"], "--locator-checkpoint no/such.safetensors"),
    (["--belief", "no/such.json"], "--belief no/such.json: no such file"),
    (["--grounding", "oracle", "--inspect"], "--inspect needs a belief"),
])
def test_bad_input_exits_2_with_a_message(args, message):
    out = run(*args, timeout=120)
    assert out.returncode == 2, out.stdout + out.stderr
    assert message in out.stderr
    assert "Traceback" not in out.stderr


def test_scene_file_settles_before_the_first_observation(tmp_path, capsys):
    """A block stacked in a scene file rests on its support once physics has run: the goal
    already holds, no action is needed (grounded at time 0 it would be neither on nor ground)."""
    from sim.scene import ObjectSpec, Pose, SceneSpec
    scene = SceneSpec((ObjectSpec("block", "block1", Pose(0.5, 0.0)),
                       ObjectSpec("block", "block2", Pose(0.5, 0.0, 0.052, 0.3))))
    scene.save(tmp_path / "scene.yaml")
    code = main(["--scene", str(tmp_path / "scene.yaml"), "--goal", "(and (on block2 block1) (ground block1))", "--json",
                 *ORACLE])
    result = json.loads(capsys.readouterr().out)
    assert code == 0 and result["success"] and result["actions"] == 0


def test_bad_scene_file_names_the_field(tmp_path):
    (tmp_path / "bad.yaml").write_text("objects:\n  - {kind: block, name: block1, pose: [0.5]}\n")
    out = run("--scene", str(tmp_path / "bad.yaml"), "--goal", "(free)", timeout=120)
    assert out.returncode == 2 and "objects[0].pose" in out.stderr and "Traceback" not in out.stderr


def test_record_writes_a_meshcat_page_framed_on_the_table(tmp_path, capsys):
    import base64
    import re
    assert main(["--task", "turn_tap", "--record", str(tmp_path / "ep.html"), *ORACLE]) == 0
    html = (tmp_path / "ep.html").read_text()
    assert html.startswith("<!DOCTYPE html>") or "<html" in html[:500]
    commands = [base64.b64decode(m) for m in re.findall(r'base64,([A-Za-z0-9+/=]{20,})"', html)]
    assert any(b"/Cameras/default/rotated/<object>" in c and b"position" in c for c in commands)
    assert any(b"set_target" in c for c in commands) and any(b"set_animation" in c for c in commands)


def test_learned_grounding_plugs_into_the_loop_from_a_checkpoint(tmp_path, capsys):
    """Any grounding checkpoint (here an untrained tiny OOTAMP) runs through the loop without a
    change to it: it grounds rendered observations, and a wrong belief is a failure, not a crash."""
    import torch
    from grounding.ootamp import OOTAMP, OOTAMPConfig
    from grounding.models import save_checkpoint
    torch.manual_seed(0)
    model = OOTAMP(OOTAMPConfig(size=16, cameras=("front",), dim=32, layers=1, heads=2, patch=8))
    save_checkpoint(tmp_path / "g.safetensors", model, "ootamp")
    code = main(["--task", "pick_and_lift", "--grounding", "learned", "--grounding-checkpoint", str(tmp_path / "g.safetensors"),
                 "--policy", "expert", "--replans", "0", "--out", str(tmp_path / "ep"), "--json"])
    result = json.loads(capsys.readouterr().out)
    assert result["task"] == "pick_and_lift" and code == (0 if result["success"] else 1)
    assert not (result["success"] and result["false_success"])
    groundings = [e for e in read_log(tmp_path / "ep" / "log.jsonl") if e["event"] == "grounding"]
    assert groundings and all(0.0 <= p <= 1.0 for p in groundings[0]["probabilities"].values())
    assert any(0.0 < p < 1.0 for p in groundings[0]["probabilities"].values())    # the network's, not the oracle's


@pytest.mark.parametrize("field, default, resolve", [
    ("fine_checkpoint", "FINE_CHECKPOINT", "fine_checkpoint"),
    ("locator_checkpoint", "LOCATOR_CHECKPOINT", "locator_checkpoint"),
])
def test_the_fine_stage_and_the_locator_are_the_committed_ones_unless_named_or_none(tmp_path, field, default, resolve):
    import integration.episode as episode
    from integration.episode import BadInput, EpisodeSpec
    committed, resolve = getattr(episode, default), getattr(episode, resolve)
    assert resolve(EpisodeSpec(policy="learned")) == (committed if committed.is_file() else None)
    assert resolve(EpisodeSpec(policy="learned", **{field: "none"})) is None
    mine = tmp_path / "mine.safetensors"
    mine.write_bytes(b"x")
    assert resolve(EpisodeSpec(policy="learned", **{field: str(mine)})) == mine
    with pytest.raises(BadInput, match="no/such"):
        resolve(EpisodeSpec(policy="learned", **{field: "no/such.safetensors"}))


def test_the_locator_is_the_policys_own_whatever_grounder_the_loop_reads(tmp_path):
    from integration.episode import LOCATOR_CHECKPOINT, EpisodeSpec, locator_checkpoint
    mine = tmp_path / "grounder.safetensors"
    mine.write_bytes(b"x")
    assert LOCATOR_CHECKPOINT.is_file() and LOCATOR_CHECKPOINT.parent.name == "checkpoints" and \
        LOCATOR_CHECKPOINT.parent.parent.name == "policy"
    assert locator_checkpoint(EpisodeSpec(grounding="learned", grounding_checkpoint=str(mine),
                                          policy="learned")) == LOCATOR_CHECKPOINT


def test_the_committed_learned_policy_runs_a_task_through_the_loop(capsys):
    """`--policy learned` renders the cameras its network reads (it crashed on a world without
    cameras) and the committed checkpoint executes pick_and_lift in physics: a learned policy at
    about 85% an action fails some seeds, so two of three seeds must succeed, none falsely."""
    wins, reasons = 0, []
    for seed in (1, 2, 3):
        code = main(["--task", "pick_and_lift", "--grounding", "oracle", "--policy", "learned", "--seed", str(seed),
                     "--replans", "1", "--json"])
        result = json.loads(capsys.readouterr().out)
        assert result["task"] == "pick_and_lift" and not result["false_success"]
        assert code == (0 if result["success"] else 1)
        wins += result["success"]
        reasons.append(result.get("reason"))
    assert wins >= 2, reasons


def test_learned_grounding_fuses_with_the_committed_belief_unless_told_none():
    from integration.benchmark import mode_name
    from integration.episode import BELIEF, EpisodeSpec, belief_file, belief_model, used_files
    learned = EpisodeSpec(grounding="learned", policy="learned")
    assert belief_file(learned) == BELIEF and BELIEF in used_files(learned) and belief_model(learned) is not None
    assert belief_file(EpisodeSpec(grounding="learned", belief="none")) is None
    assert belief_file(EpisodeSpec(grounding="oracle")) is None               # oracle readings need none
    assert belief_file(EpisodeSpec(grounding="oracle", belief=str(BELIEF))) == BELIEF
    assert mode_name("learned", "learned", 3, None, belief_file(learned) is not None) == "learned+learned+belief_replans3"
    assert mode_name("learned", "learned", 3, None, True, see_goal=False) == "learned+learned+belief+stop-on-belief_replans3"
    assert mode_name("learned", "learned", 3, None, False, see_goal=False) == "learned+learned_replans3"


def test_inspection_is_on_wherever_there_is_a_belief_unless_told_not():
    from integration.episode import BadInput, EpisodeSpec, check_modes, inspects
    assert inspects(EpisodeSpec(grounding="learned", policy="learned"))
    assert not inspects(EpisodeSpec(grounding="learned", inspect=False))
    assert not inspects(EpisodeSpec(grounding="learned", belief="none"))      # nothing doubted: no look
    assert not inspects(EpisodeSpec(grounding="oracle"))
    with pytest.raises(BadInput, match="needs a belief"):
        check_modes(EpisodeSpec(grounding="learned", belief="none", inspect=True))

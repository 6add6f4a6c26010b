"""A damaged, truncated or foreign checkpoint is bad input: one line naming the file, exit 2, from
every command that loads one (`run_task`, `policy.evaluate`, `grounding.evaluate`)."""
import shutil

import pytest

from common.checkpoints import card_path

POLICY = "policy/checkpoints/policy.safetensors"
GROUNDER = "grounding/checkpoints/grounder.safetensors"


def flipped(tmp_path, source: str) -> str:
    """A copy of `source` with its card and one byte of its tensor data flipped."""
    dest = tmp_path / "damaged.safetensors"
    shutil.copyfile(source, dest)
    shutil.copyfile(card_path(source), card_path(dest))
    data = bytearray(dest.read_bytes())
    data[-100] ^= 0xFF
    dest.write_bytes(bytes(data))
    return str(dest)


def truncated(tmp_path, source: str) -> str:
    """The first half of `source`, without a card (as a training run's file would be)."""
    dest = tmp_path / "truncated.safetensors"
    data = open(source, "rb").read()
    dest.write_bytes(data[: len(data) // 2])
    return str(dest)


def one_error_line(err: str, path: str) -> None:
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and path in lines[0] and "Traceback" not in err, err


@pytest.mark.parametrize("make", [flipped, truncated])
def test_run_task_refuses_a_bad_policy_checkpoint(tmp_path, capsys, make):
    from integration.run_task import main
    path = make(tmp_path, POLICY)
    assert main(["--task", "pick_and_lift", "--policy", "learned", "--policy-checkpoint", path]) == 2
    one_error_line(capsys.readouterr().err, path)


def test_run_task_refuses_a_grounder_whose_card_does_not_match(tmp_path, capsys):
    from integration.run_task import main
    path = flipped(tmp_path, GROUNDER)
    assert main(["--task", "pick_and_lift", "--grounding", "learned", "--grounding-checkpoint", path]) == 2
    assert "sha256" in capsys.readouterr().err


def test_policy_evaluate_refuses_a_damaged_checkpoint(tmp_path, capsys):
    from policy.evaluate.cli import main
    path = flipped(tmp_path, POLICY)
    assert main([path, "--actions", "pick", "--trials", "1", "--out", str(tmp_path / "run"), "--no-progress"]) == 2
    one_error_line(capsys.readouterr().err, path)


def test_policy_evaluate_refuses_a_grounder_as_policy(tmp_path, capsys):
    from policy.evaluate.cli import main
    assert main([GROUNDER, "--actions", "pick", "--trials", "1", "--out", str(tmp_path / "run"), "--no-progress"]) == 2
    one_error_line(capsys.readouterr().err, GROUNDER)


@pytest.mark.parametrize("make", [flipped, truncated])
def test_grounding_evaluate_refuses_a_bad_checkpoint(tmp_path, capsys, make):
    from grounding.evaluate.metrics import main
    path = make(tmp_path, GROUNDER)
    assert main([path, "--data", str(tmp_path / "no-cache"), "--out", str(tmp_path / "eval")]) == 2
    one_error_line(capsys.readouterr().err, path)

"""The main job: `python -m integration.run_task` plans the default task and every other one."""
import subprocess
import sys
from pathlib import Path

import pytest

from integration.run_task import DEFAULT_TASK, main, task_names

REPO = Path(__file__).resolve().parents[2]


def test_default_run_as_a_fresh_user_would():
    out = subprocess.run([sys.executable, "-m", "integration.run_task"], capture_output=True,
                         text=True, cwd=REPO, timeout=120)
    assert out.returncode == 0, out.stderr
    assert f"task: {DEFAULT_TASK}" in out.stdout
    steps = [l for l in out.stdout.splitlines() if l.strip()[:2].rstrip(".").isdigit()]
    assert len(steps) >= 2 and "success" in out.stdout.splitlines()[-1]


@pytest.mark.parametrize("task", task_names())
def test_every_task_plans(task, capsys):
    assert main(["--task", task]) == 0
    assert "plan (" in capsys.readouterr().out

"""Inference stands apart from training and evaluation: the learned main job imports no module of
`grounding.train`, `grounding.evaluate`, `policy.train` or `policy.evaluate`, and it reads no truth
of the (sealed) world but the scorer's."""
import json
import re
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
OFF_LIMITS = ("grounding.train", "grounding.evaluate", "policy.train", "policy.evaluate")


def imported_modules(stderr: str) -> set[str]:
    """Module names from `python -X importtime`'s report (one `import time: ... | name` line each)."""
    return {m.group(1).strip() for m in re.finditer(r"^import time:.*\|\s*(\S+)\s*$", stderr, re.M)}


def test_the_learned_main_job_imports_no_trainer_no_evaluation_and_no_truth():
    out = subprocess.run([sys.executable, "-X", "importtime", "-m", "integration.run_task", "--task", "pick_and_lift",
                          "--grounding", "learned", "--policy", "learned", "--seed", "1", "--replans", "0", "--json"],
                         capture_output=True, text=True, cwd=REPO, timeout=600)
    assert out.returncode in (0, 1), out.stdout[-2000:] + out.stderr[-2000:]    # an episode ran to its end
    modules = imported_modules(out.stderr)
    used = {"grounding.grounder", "grounding.models", "grounding.parts_head", "policy.learned", "policy.executor",
            "policy.fine", "policy.monitor"}
    assert used <= modules, sorted(used - modules)           # the learned path did run
    assert not [m for m in modules if m.startswith(OFF_LIMITS)], sorted(m for m in modules if m.startswith(OFF_LIMITS))
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result["truth_reads"] == {"scorer": 1}, result      # the world is sealed: any other read raises
    assert "TruthSealed" not in result["reason"]

"""integration.benchmark's seed ranges: random:N draws from the range asked, a run that mixes ranges
(in its seeds or with its OUT) is refused, episodes and results name their range (no physics)."""
from __future__ import annotations

import json

import pytest

from common.seeds import BENCHMARK, CHAIN_FIT, CHAIN_VALIDATION
from integration import benchmark
from sim.tasks import CURRENT_VERSION

MODE = "oracle+expert_replans3"


def _episode(out, task, seed, success=True, **extra):
    path = out / "episodes" / MODE / task / f"{seed}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"task": task, "seed": seed, "success": success, "cause": None if success else "slipped",
                                "steps_done": 2, "replans": 0, "wall_seconds": 1.0, "mode": MODE, **extra}))


@pytest.fixture
def no_episodes(monkeypatch):
    """Fail the test if the benchmark starts an episode."""
    monkeypatch.setattr(benchmark, "_run_job", lambda job: pytest.fail(f"ran {job['task']} {job['seed']}"))


def test_random_n_draws_the_compositions_of_the_range():
    assert benchmark.select_tasks("random:3,stack_blocks", CHAIN_FIT) == [
        f"random-v{CURRENT_VERSION}-{CHAIN_FIT + i}" for i in range(3)] + ["stack_blocks"]
    with pytest.raises(ValueError, match="random:N"):
        benchmark.select_tasks("random:x")


def test_a_run_that_mixes_ranges_is_refused(tmp_path, capsys, no_episodes):
    out = tmp_path / "bench"
    # a composition of the test range in a validation run
    assert benchmark.main(["--tasks", f"random-v1-{BENCHMARK + 3}", "--episodes", "1", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "mix ranges" in err and len(err.strip().splitlines()) == 1
    # more episodes than the range holds
    assert benchmark.main(["--tasks", "stack_blocks", "--episodes", "2000000", "--out", str(out)]) == 2
    assert "--episodes" in capsys.readouterr().err
    # an OUT of validation episodes takes no test run, and an OUT made before ranges were recorded is read by its seeds
    _episode(out, "stack_blocks", CHAIN_VALIDATION, range="validation")
    assert benchmark.main(["--tasks", "stack_blocks", "--episodes", "1", "--range", "test", "--out", str(out)]) == 2
    assert "holds episodes of the validation range" in capsys.readouterr().err
    old = tmp_path / "old"
    _episode(old, "stack_blocks", BENCHMARK)
    assert benchmark.main(["--tasks", "stack_blocks", "--episodes", "1", "--out", str(old)]) == 2
    assert "holds episodes of the test range" in capsys.readouterr().err
    assert not (out / "episodes" / MODE / "command.txt").exists()   # a refused run writes nothing


def test_a_run_in_its_own_range_resumes_and_reports_the_range(tmp_path, capsys, no_episodes):
    out = tmp_path / "bench"
    names = benchmark.select_tasks("random:2", CHAIN_FIT)
    for name, ok in zip(names, (True, False)):
        _episode(out, name, CHAIN_FIT, ok, range="fit", generator_version=CURRENT_VERSION)
    assert benchmark.main(["--tasks", "random:2", "--episodes", "1", "--range", "fit", "--out", str(out)]) == 0
    assert "0 episodes to run (2 already done)" in capsys.readouterr().out
    results = json.loads((out / "results.json").read_text())[MODE]
    pooled = results[f"random-v{CURRENT_VERSION}"]
    assert (pooled["episodes"], pooled["successes"], pooled["compositions"], pooled["range"]) == (2, 1, 2, "fit")
    assert pooled["tasks_failed"] == [names[1]] and results[names[0]]["generator_version"] == CURRENT_VERSION
    md = (out / "results.md").read_text()
    assert "the fit range" in md and f"| random-v{CURRENT_VERSION} | 1/2 " in md and f"| {names[0]} |" not in md


def test_an_episode_file_names_its_range_and_generator_version(tmp_path, monkeypatch):
    import integration.episode

    class Result:
        def to_dict(self):
            return {"task": "random-v1-8000000", "seed": CHAIN_FIT, "success": True}

    monkeypatch.setattr(integration.episode, "run_episode", lambda spec, config, out=None: Result())
    path = tmp_path / "e.json"
    benchmark._run_job({"task": "random-v1-8000000", "seed": CHAIN_FIT, "grounding": "oracle", "policy": "expert",
                        "replans": 3, "disturb": None, "mode": MODE, "path": str(path), "range": "fit"})
    saved = json.loads(path.read_text())
    assert saved["range"] == "fit" and saved["generator_version"] == 1 and saved["mode"] == MODE

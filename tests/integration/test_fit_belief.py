"""integration.fit_belief: fitted on logged fit-range episodes, refusing any other range."""
import json

import numpy as np
import pytest

from integration.artifacts import EventLog
from integration.belief import BeliefModel
from integration.benchmark import main as benchmark
from integration.fit_belief import main as fit_main
from integration.interfaces import ExpertExecutor, OracleGrounder
from integration.loop import Episode, LoopConfig
from sim.tasks import get_task, settled_world


class Blind(OracleGrounder):
    """The simulator's state read with confidence 0.9, except `empty`, read as a coin flip."""

    name = "blind"

    def __init__(self, world, seed):
        super().__init__(world)
        self.rng = np.random.default_rng(seed)

    def ground(self, observation, objects, references):
        out = {}
        for a, v in super().ground(observation, objects, references).items():
            out[a] = float(self.rng.uniform(0.05, 0.95)) if a.name == "empty" else (0.9 if v else 0.1)
        return out


@pytest.fixture(scope="module")
def fit_run(tmp_path_factory):
    run = tmp_path_factory.mktemp("belief-fit")
    task = get_task("pick_and_lift")
    for seed in (8_000_000, 8_000_001):
        scene = task.scene(seed)
        world = settled_world(scene)
        logs = run / "logs" / "blind+expert_replans1" / task.name / str(seed)
        log = EventLog(logs / "log.jsonl")
        r = Episode(world, task.name, task.goal(scene), task.objects(scene), Blind(world, seed), ExpertExecutor(seed),
                    LoopConfig(replans=1, record_truth=True), seed=seed, on_event=log).run()
        log.close()
        # each grounding followed by an inspection's reading of it that sees every atom right (`empty` too)
        events = [json.loads(x) for x in (logs / "log.jsonl").read_text().splitlines()]
        out = []
        for e in events:
            out.append(e)
            if e["event"] == "grounding":
                truth = set(e["truth"])
                out.append({**e, "view": "inspect",
                            "probabilities": {a: (0.999 if a in truth else 0.001) for a in e["probabilities"]}})
        (logs / "log.jsonl").write_text("".join(json.dumps(e) + "\n" for e in out))
        result = run / "episodes" / "blind+expert_replans1" / task.name / f"{seed}.json"
        result.parent.mkdir(parents=True, exist_ok=True)
        result.write_text(json.dumps({**r.to_dict(), "range": "fit"}))
    return run


def test_an_uninformative_predicate_gets_a_low_weight_and_the_rest_a_high_one(fit_run, tmp_path):
    assert fit_main([str(fit_run), "--out", str(tmp_path / "belief.json"), "--grid", "11", "--min-atoms", "10"]) == 0
    model = BeliefModel.load(tmp_path / "belief.json")
    assert model.weights["scene/empty"] <= 0.2
    assert model.weights["inspect/empty"] >= 0.6          # an inspection's reading of it, fitted on its own
    assert model.weights["scene/holding"] >= 0.6 and model.weights["scene/left"] >= 0.6
    assert model.carry["left"] < 1.0          # a lifted object's spatial relations change without an effect
    assert 0.5 < model.effects_done["pick"] <= 1.0 and "lift" in model.effects_done
    assert "2 fit-range episodes" in model.fitted_on
    report = json.loads((tmp_path / "belief.report.json").read_text())
    assert report["executions"]["pick done"][1] >= 2


def test_other_ranges_and_runs_without_truth_are_refused(fit_run, tmp_path, capsys):
    other = tmp_path / "val"
    for f in fit_run.rglob("*"):
        if f.is_file():
            dest = other / f.relative_to(fit_run)
            dest.parent.mkdir(parents=True, exist_ok=True)
            text = f.read_text()
            dest.write_text(text.replace('"range": "fit"', '"range": "validation"') if f.suffix == ".json" else text)
    assert fit_main([str(other), "--out", str(tmp_path / "b.json")]) == 2
    assert "validation range" in capsys.readouterr().err
    assert fit_main([str(tmp_path / "nothing"), "--out", str(tmp_path / "b.json")]) == 2
    assert "no episode logs" in capsys.readouterr().err
    assert benchmark(["--tasks", "pick_and_lift", "--episodes", "1", "--record-truth", "--out", str(tmp_path / "b")]) == 2
    assert "only with --range fit" in capsys.readouterr().err


def test_the_shipped_belief_model_loads_and_was_fitted_on_the_fit_range():
    from pathlib import Path
    from integration.belief import BeliefModel
    path = Path(__file__).resolve().parents[2] / "integration" / "belief.json"
    model = BeliefModel.load(path)
    assert "fit-range episodes" in model.fitted_on and "--out integration/belief.json" in model.fitted_on
    assert all(0.0 <= w <= 1.0 for w in model.weights.values()) and 0.0 < model.reliability("pick", True) <= 1.0

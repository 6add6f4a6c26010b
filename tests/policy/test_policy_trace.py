"""benchmarks/policy_trace.py: a policy's keypoints beside the expert's labels in closed loop."""
import numpy as np

from planner import Action


class Offset:
    """A policy that goes where the expert's label is, 2 cm to the side (it reads the traced labels)."""

    needs_observation = False

    def __init__(self):
        self.traced = None

    def predict(self, observation, action: Action, references, step):
        from policy.executor import Prediction
        from sim.keypoint import Keypoint
        labels = self.traced.labels
        if step >= len(labels):
            return Prediction(labels[-1], 1.0)
        k = labels[step]
        return Prediction(Keypoint(k.position + [0.0, 0.02, 0.0], k.quaternion, k.gripper_open), 0.0)


def test_each_step_is_set_beside_the_experts_label(load_script, monkeypatch):
    trace = load_script("policy_trace")
    policy = Offset()
    real = trace.Traced

    def traced(p):
        t = real(p)
        policy.traced = t
        return t

    monkeypatch.setattr(trace, "Traced", traced)
    (t,) = trace.trace(policy, "pick", range(1), 3_000_000)
    assert t["task"] == "stack_blocks" and t["seed"] == 3_000_000
    moves = [r for r in t["rows"] if "error_cm" in r]
    assert len(moves) == 4 and all(abs(r["error_cm"] - 2.0) < 1e-6 and r["rotation_deg"] < 1e-3 for r in moves)
    assert all(np.allclose(r["delta_cm"], [0, 2, 0]) for r in moves)
    assert t["rows"][-1]["done"] == 1.0
    text = trace.markdown([t], "cmd")
    assert "step 0: 2.00 cm [0.0, 2.0, 0.0], 0.0 deg" in text
    assert trace.main(["x.safetensors", "--action", "fly"]) == 2


def test_a_failed_expert_prefix_is_retried_on_the_next_seed(load_script, monkeypatch):
    from policy import evaluate
    trace = load_script("policy_trace")
    seeds = []

    def attempt(task, action, seed, policy):
        seeds.append(seed)
        if len(seeds) < 3:
            raise evaluate.PrefixFailure("expert_ik_infeasible", "no")
        return {"success": True, "cause": None}, None

    monkeypatch.setattr(evaluate, "attempt", attempt)
    (t,) = trace.trace(Offset(), "pick", range(1), 3_000_000)
    assert seeds == [3_000_000, 3_100_000, 3_200_000] and t["seed"] == 3_200_000 and t["success"]
    seeds.clear()
    assert trace.trace(Offset(), "pick", range(1), 3_000_000, attempts=2) == []       # given up: left out


def test_target_offsets_split_the_prediction_along_and_across_the_labels_direction(load_script):
    trace = load_script("policy_trace")
    target = np.array([0.5, 0.0, 0.1])
    got = trace.target_offsets([0.51, 0.02, 0.3], [0.56, 0.0, 0.2], target)      # label 6 cm out along +x
    assert np.isclose(got["out_cm"], 6.0) and np.isclose(got["along_cm"], 1.0) and np.isclose(got["across_cm"], 2.0)
    got = trace.target_offsets([0.5, -0.03, 0.0], [0.5, 0.05, 0.0], target)      # along +y: -3 cm along, 0 across
    assert np.isclose(got["along_cm"], -3.0) and np.isclose(got["across_cm"], 0.0)
    assert trace.target_offsets([0.6, 0.0, 0.0], [0.5, 0.0, 0.3], target) == {}   # label over the target

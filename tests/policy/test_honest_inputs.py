"""The learned policy's trials run on a sealed world: the expert's prefix and the scorer read truth,
the policy, its executor and their motion planner only the cameras and the robot's own state."""
from common.seeds import VALIDATION
from policy import DEFAULT_CHECKPOINT, DEFAULT_FINE
from grounding import DEFAULT_CHECKPOINT as GROUNDER
from policy.evaluate.trials import attempt


def test_a_learned_trial_reads_truth_only_for_the_prefix_and_the_scorer():
    result, world = attempt("stack_blocks", "put-on", VALIDATION + 1, str(DEFAULT_CHECKPOINT), fine=str(DEFAULT_FINE),
                            locator=str(GROUNDER))
    assert world.sealed
    assert "TruthSealed" not in result["message"], result["message"]
    assert result["cause"] != "error", result["message"]
    assert set(world.privileged_uses) == {"prefix", "scorer"}, world.privileged_uses
    assert result["keypoints"] >= 2     # the policy moved: a transit around what the cameras saw, then lines

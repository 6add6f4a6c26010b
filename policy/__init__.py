"""policy: learned skills (observation + action + its arguments' references -> keypoints).

`load_executor(checkpoint, fine, locator)` is what `integration` uses (`--policy learned`, with the committed fine stage
and locator); `load_policy` gives
the bare `KeypointPolicy`. `DEFAULT_CHECKPOINT`, `DEFAULT_FINE` and `DEFAULT_LOCATOR` are the shipped policy, its fine
stage and its locator: the grounder (with its parts head beside it) the policy was trained and evaluated with, which
also judges its retried actions. Imports are lazy so that `import policy` stays light."""
from pathlib import Path

CHECKPOINTS = Path(__file__).resolve().parent / "checkpoints"
DEFAULT_CHECKPOINT = CHECKPOINTS / "policy.safetensors"
DEFAULT_FINE = CHECKPOINTS / "fine.safetensors"
DEFAULT_LOCATOR = CHECKPOINTS / "locator.safetensors"


def load_policy(checkpoint, device: str = "cpu", fine=None, locator=None, **refinement):
    """The `LearnedPolicy` of `checkpoint`; `fine`: a fine-stage checkpoint (`policy.fine`) that
    refines its first keypoints; `locator`: a grounding checkpoint that locates the arguments;
    `refinement`: `refine` and `refine_actions`, how and for which actions the located positions are
    refined (`policy.learned.load_policy`; by default slide-on's, `REFINED_ACTIONS`)."""
    from policy.learned import load_policy as load
    return load(checkpoint, device, fine, locator, **refinement)


def load_executor(checkpoint, fine=None, locator=None):
    """A `PolicyExecutor` (the loop's skill executor) running the learned policy of `checkpoint`
    (`fine`, `locator`: as `load_policy`'s); the grounder `locator` also judges whether its
    `retry_actions` did what they should (`policy.monitor`)."""
    from policy.executor import PolicyExecutor
    from policy.monitor import load_monitor
    return PolicyExecutor(load_policy(checkpoint, fine=fine, locator=locator),
                          monitor=None if locator is None else load_monitor(locator))

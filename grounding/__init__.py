"""grounding: learned domain grounding (observation + reference images -> atom probabilities).

`load_grounder(checkpoint)` is what `integration` uses (`--grounding learned`); `DEFAULT_CHECKPOINT` is
the shipped grounder. Imports are lazy so that `import grounding` stays light."""
from pathlib import Path

CHECKPOINTS = Path(__file__).resolve().parent / "checkpoints"
DEFAULT_CHECKPOINT = CHECKPOINTS / "grounder.safetensors"   # a byte copy of pertamp.safetensors (its card says so)


def load_grounder(checkpoint):
    from grounding.grounder import load_grounder as load
    return load(checkpoint)

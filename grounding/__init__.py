"""grounding: learned domain grounding (observation + reference images -> atom probabilities).

`load_grounder(checkpoint)` is what `integration` uses (`--grounding learned`)."""


def load_grounder(checkpoint):
    from grounding.grounder import load_grounder as load
    return load(checkpoint)

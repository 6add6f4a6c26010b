"""Whether an action did what it should, seen by the learned grounding: the skill executor's own
check before it ends an action (`policy.executor.ExecutorConfig.retry_actions`).

A slide that pushes a block 1-2 cm off its line turns it aside, and the policy, which pushes on
towards the pad, then slides past it (docs/policy/executor.md). Asked afterwards whether the
block is on the pad, the grounder tells: the executor then starts the action over from where the
block lies, within the action's keypoint budget.

The grounder's verdict is trusted only where its refinement saw the arguments it judged: an argument
of a type that stands (`grounding.refine.stands`: at least 4 cm tall at its default size)
must have a colour part that rises at least `RISE` above the table where the grounder located it
(`grounding.refine.Parts.shapes`, its 95th-percentile height). A blue block beside a navy pad is
otherwise located on the pad, whose part is flat, and judged on it (docs/policy/locator_stand_errors.md).
Kinds the refinement leaves as located (`RefineConfig.skip_types`) are not asked to be seen.

The check sees only what the robot has: the cameras' images, their calibration, the objects'
reference images and the problem's objects with their types (as the planner does).
"""
from __future__ import annotations

from pathlib import Path
from typing import Mapping, NamedTuple

import numpy as np

from grounding.refine import RISE      # m: how high a standing argument's part must rise to be seen
from planner import Action, Atom


def add_effects(domain, action: Action) -> list[Atom]:
    """The atoms `action` makes true (its schema's add list, bound to its arguments); KeyError for
    an action the domain does not have, ValueError for the wrong number of arguments."""
    schema = domain.schema(action.name)
    if len(action.args) != len(schema.parameters):
        raise ValueError(f"{action}: '{schema.name}' takes {len(schema.parameters)} argument(s)")
    binding = {var: obj for (var, _), obj in zip(schema.parameters, action.args)}
    return [Atom(a[0], *(binding.get(t, t) for t in a[1:])) for a in schema.add]


class Judgement(NamedTuple):
    """The monitor's reading of one observation: each add effect the grounder judges -> its probability;
    each argument that should stand -> how high (m) its colour part rises above the table (NaN: no part);
    those not seen standing (below `RISE` or NaN)."""
    probabilities: dict[Atom, float]
    unseen: tuple[str, ...]
    rises: dict[str, float]

    def holds(self, threshold: float) -> bool:
        return not self.unseen and all(v >= threshold for v in self.probabilities.values())


class EffectsMonitor:
    """The grounder's verdict on an action's add effects: each must have probability at least
    `threshold` (an effect the grounder has no atom for is not judged), and the arguments that stand must
    have been seen standing (module doc; only for a grounder that says what it refined, `ground_parts`)."""

    def __init__(self, grounder, domain: str = "tabletop", threshold: float = 0.5):
        from planner import load_domain
        if not 0.0 < threshold < 1.0:
            raise ValueError(f"EffectsMonitor: threshold in (0, 1), got {threshold}")
        self.grounder = grounder
        self.domain = load_domain(domain)
        self.threshold = threshold

    def judge(self, observation, action: Action, objects: Mapping[str, str],
              references: Mapping[str, np.ndarray]) -> Judgement:
        """The `Judgement` of `action` on `observation` of `objects` (name -> PDDL type) with their
        reference images."""
        from grounding.refine import SHAPE_FIELDS, stands
        if hasattr(self.grounder, "ground_parts"):
            p, parts = self.grounder.ground_parts(observation, objects, references)
        else:
            p, parts = self.grounder.ground(observation, objects, references), None
        effects = {a: p[a] for a in add_effects(self.domain, action) if a in p}
        rises: dict[str, float] = {}
        if parts is not None:
            names, high = list(objects), SHAPE_FIELDS.index("high")
            skip = getattr(getattr(self.grounder, "refine", None), "skip_types", ())
            for arg in dict.fromkeys(action.args):
                kind = objects.get(arg)
                if kind is None or kind in skip or not stands(kind):
                    continue
                rises[arg] = float(parts.shapes[names.index(arg), high])
        unseen = tuple(a for a, h in rises.items() if not h >= RISE)     # flat, or no part at all (NaN)
        return Judgement(effects, unseen, rises)

    def probabilities(self, observation, action: Action, objects: Mapping[str, str],
                      references: Mapping[str, np.ndarray]) -> dict[Atom, float]:
        """Each add effect of `action` the grounder judges -> its probability (`judge`)."""
        return self.judge(observation, action, objects, references).probabilities

    def holds(self, observation, action: Action, objects: Mapping[str, str],
              references: Mapping[str, np.ndarray]) -> bool:
        return self.judge(observation, action, objects, references).holds(self.threshold)


_MONITORS: dict[str, EffectsMonitor] = {}


def load_monitor(checkpoint: str | Path) -> EffectsMonitor:
    """The `EffectsMonitor` of a grounding checkpoint (`grounding.load_grounder`: its refinement,
    consistency rules and parts head), loaded once per process."""
    key = str(checkpoint)
    if key not in _MONITORS:
        from grounding import load_grounder
        _MONITORS[key] = EffectsMonitor(load_grounder(checkpoint))
    return _MONITORS[key]

"""Whether an action did what it should, seen by the learned grounding: the skill executor's own
check before it ends an action (`policy.executor.ExecutorConfig.retry_actions`).

A slide that pushes a block 1-2 cm off its line turns it aside, and the policy, which pushes on
towards the pad, then slides past it (docs/policy/slide_retry.md). Asked afterwards whether the
block is on the pad, the grounder tells: the executor then starts the action over from where the
block lies, within the action's keypoint budget. The check sees only what the robot has: the
cameras' images, their calibration, the objects' reference images and the problem's objects with
their types (as the planner does).
"""
from __future__ import annotations

from pathlib import Path
from typing import Mapping

import numpy as np

from planner import Action, Atom


def add_effects(domain, action: Action) -> list[Atom]:
    """The atoms `action` makes true (its schema's add list, bound to its arguments); KeyError for
    an action the domain does not have, ValueError for the wrong number of arguments."""
    schema = domain.schema(action.name)
    if len(action.args) != len(schema.parameters):
        raise ValueError(f"{action}: '{schema.name}' takes {len(schema.parameters)} argument(s)")
    binding = {var: obj for (var, _), obj in zip(schema.parameters, action.args)}
    return [Atom(a[0], *(binding.get(t, t) for t in a[1:])) for a in schema.add]


class EffectsMonitor:
    """The grounder's verdict on an action's add effects: each must have probability at least
    `threshold` (an effect the grounder has no atom for is not judged)."""

    def __init__(self, grounder, domain: str = "tabletop", threshold: float = 0.5):
        from planner import load_domain
        if not 0.0 < threshold < 1.0:
            raise ValueError(f"EffectsMonitor: threshold in (0, 1), got {threshold}")
        self.grounder = grounder
        self.domain = load_domain(domain)
        self.threshold = threshold

    def probabilities(self, observation, action: Action, objects: Mapping[str, str],
                      references: Mapping[str, np.ndarray]) -> dict[Atom, float]:
        """Each add effect of `action` the grounder judges -> its probability, on `observation` of
        `objects` (name -> PDDL type) with their reference images."""
        p = self.grounder.ground(observation, objects, references)
        return {a: p[a] for a in add_effects(self.domain, action) if a in p}

    def holds(self, observation, action: Action, objects: Mapping[str, str],
              references: Mapping[str, np.ndarray]) -> bool:
        return all(v >= self.threshold for v in self.probabilities(observation, action, objects, references).values())


_MONITORS: dict[str, EffectsMonitor] = {}


def load_monitor(checkpoint: str | Path) -> EffectsMonitor:
    """The `EffectsMonitor` of a grounding checkpoint (`grounding.load_grounder`: its refinement,
    consistency rules and parts head), loaded once per process."""
    key = str(checkpoint)
    if key not in _MONITORS:
        from grounding import load_grounder
        _MONITORS[key] = EffectsMonitor(load_grounder(checkpoint))
    return _MONITORS[key]

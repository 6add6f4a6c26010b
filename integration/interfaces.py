"""The two interfaces the ground-plan-act-monitor loop depends on, and the oracle/expert ones.

`grounding/` and `policy/` implement these Protocols without importing `integration/`: a
*grounder* turns an observation, the scene's objects and their reference images into the
probability of every candidate atom; a *skill executor* runs one ground action in the world and
says how it went. The implementations here are the privileged ones used for measurement:

- `OracleGrounder(world)`: the simulator's own symbolic state (`sim.predicates.true_atoms`),
  probabilities 0 or 1; it reads the world, not the observation.
- `ExpertExecutor()`: the motion-planning expert (`sim.expert.Expert`) executing one action.
"""
from __future__ import annotations

from typing import Mapping, Protocol, Sequence, runtime_checkable

import numpy as np

from planner import Action, Atom
from sim.cameras import Observation
from common.outcome import Outcome


@runtime_checkable
class Grounder(Protocol):
    """Observation + objects + reference images -> probability of every candidate atom."""

    name: str
    needs_observation: bool
    """Whether `ground` reads the observation (the loop renders the cameras only then)."""
    positions: Mapping[str, np.ndarray]
    """The objects' centres (world metres) as the last `ground` saw them (empty: unknown): where
    the loop's inspection looks."""
    unseen: frozenset[str]
    """The objects the last `ground`'s cameras did not find (empty: all found, or not known): a
    belief keeps their atoms' predictions."""

    def ground(self, observation: Observation | None, objects: Mapping[str, str],
               references: Mapping[str, np.ndarray]) -> dict[Atom, float]:
        """Probability that each atom of `sim.predicates.all_ground_atoms(objects)` holds."""
        ...


@runtime_checkable
class SkillExecutor(Protocol):
    """World + ground action -> `sim.skill.Outcome` (with a cause when it did not complete)."""

    name: str

    def execute(self, world, action: Action, upcoming: Sequence[Action] = (),
                references: Mapping[str, np.ndarray] | None = None) -> Outcome:
        """Run `action` in `world` (advancing physics); `upcoming` are the plan's later actions
        (symbolic context an executor may use, e.g. how to grasp for what comes next);
        `references` the objects' reference images (what a learned policy conditions on)."""
        ...


class OracleGrounder:
    """The simulator's symbolic state: privileged, for measurement (probabilities 0 or 1)."""

    name = "oracle"
    needs_observation = False

    def __init__(self, world):
        self.world = world
        self.positions: dict[str, np.ndarray] = {}
        self.unseen: frozenset[str] = frozenset()

    def ground(self, observation, objects, references) -> dict[Atom, float]:
        from sim.predicates import all_ground_atoms, true_atoms
        with self.world.privileged("oracle"):
            snap = self.world.snapshot()
        true = true_atoms(snap)
        self.positions = {n: np.asarray(snap.objects[n].pose)[:3, 3].copy() for n in objects if n in snap.objects}
        return {a: float(a in true) for a in all_ground_atoms(objects)}


class ExpertExecutor:
    """The motion-planning expert executing one action (keypoints from the objects' true poses)."""

    name = "expert"

    def __init__(self, seed: int = 0):
        self.seed = seed
        self._expert = None

    def execute(self, world, action: Action, upcoming: Sequence[Action] = (), references=None) -> Outcome:
        from sim.expert import Expert
        from sim.motion import MotionFailure
        if self._expert is None or self._expert.world is not world:
            with world.privileged("expert"):
                self._expert = Expert(world, seed=self.seed, record=False)
        t0 = world.time
        try:
            with world.privileged("expert"):
                trace = self._expert.execute([action], then=upcoming)
        except MotionFailure as err:
            return Outcome(False, err.cause, str(err), sim_seconds=world.time - t0)
        except (ValueError, KeyError, RuntimeError) as err:   # e.g. an action that a wrong grounding
            # planned (a pick of what is already held): a failed action, not a crashed episode
            return Outcome(False, "error", f"{type(err).__name__}: {err}", sim_seconds=world.time - t0)
        return Outcome(True, None, "", len(trace.keypoints), world.time - t0)

"""`LearnedPolicy`: a trained `KeypointNet` behind the executor's `KeypointPolicy` interface.

    policy = load_policy("policy/checkpoints/policy.safetensors")
    prediction = policy.predict(observation, Action("pick", "block1"), references, step)

It sees only the observation (images, calibration, joint state), the action symbol, the
reference images of the action's arguments (the first two, as the frame cache keeps them; a
whole-scene policy, `PolicyConfig.whole_scene`, those of every object it is given) and the
step; inputs are made by `grounding.inputs.from_observation`, exactly as training's cache. With a
fine stage (`policy.fine.FineStage`), the first keypoint of an action it knows (and, for a two-step
stage, the one after the approach) is refined from a closer look at the full-resolution images around it.
With a locator (a grounder with `locate`, `load_policy(..., locator=F)`), the arguments' positions that
anchor its keypoints and make its pair geometry are the grounder's, which is shown every object of the
scene that the references name, in place of the policy encoder's own (which sees only the arguments):
the rest of the scene tells the grounder which object is which. With `refine` (a
`grounding.refine.RefineConfig`), those positions are first refined from the locator's cameras at full
resolution, as the learned grounder refines its own (x and y; the height stays), for the actions in
`refine_actions` (None: every one). By default only slide-on's are (`REFINED_ACTIONS`): a push through
the block's centre must be on its line to about a centimetre (docs/policy/push_tolerance.md), while the
policy's grasps learned the grounder's own biases (docs/policy/executor.md). The refinement asks an
argument of a type that stands to be found standing (`grounding.refine.RISE`, `RefineConfig.stand`: a
blue block beside a navy pad is otherwise located on the pad, docs/policy/locator_stand_errors.md); it
reads the objects' PDDL types, which the executor gives a policy that `needs_types` (the problem's
objects, as the planner knows them).
"""
from __future__ import annotations

from pathlib import Path
from typing import Mapping

import numpy as np
import torch

from grounding.inputs import from_observation
from grounding.refine import RISE
from planner import Action
from policy.executor import Prediction
from policy.model import ARGUMENTS, KeypointNet, actions
from sim.dataset import DatasetError
from sim.keypoint import Keypoint, matrix_to_quaternion


REFINED_ACTIONS: tuple[str, ...] = ("slide-on",)
"""The actions whose located arguments are refined by default (module doc)."""


def checked_actions(names) -> tuple[str, ...] | None:
    """`refine_actions` as a tuple of the policy's action names (None stays None: every action);
    ValueError naming what is wrong."""
    if names is None:
        return None
    if isinstance(names, str) or any(a not in actions() for a in names):
        raise ValueError(f"refine_actions: names of the policy's actions (or None: every one), got {names!r}")
    return tuple(names)


class LearnedPolicy:
    needs_observation = True

    def __init__(self, net: KeypointNet, device: str = "cpu", fine=None, locator=None, refine=None,
                 refine_actions: tuple[str, ...] | None = REFINED_ACTIONS):
        self.net = net.to(device).eval()
        self.device = device
        self.fine = fine
        self.refine = refine
        self.refine_actions = checked_actions(refine_actions)
        if locator is not None and not getattr(locator.config, "locate", False):
            raise ValueError("the locator is a grounder without `locate`: it cannot say where the arguments are")
        self.locator = None if locator is None else locator.to(device).eval()

    def _scene(self, observation, args: list[str], references: Mapping[str, np.ndarray]) -> dict:
        """The policy's scene: the arguments as its slots, or, whole-scene, every object that has a
        reference, with `arguments` saying which slots the action's arguments are."""
        if not self.net.config.whole_scene:
            return from_observation(observation, args, references, self.net.size, self.net.cameras)
        everything = list(references)
        scene = from_observation(observation, everything, references, self.net.size, self.net.cameras)
        return self._with_arguments(scene, everything, args)

    @staticmethod
    def _with_arguments(scene: dict, everything: list[str], args: list[str]) -> dict:
        slots = [everything.index(a) for a in args] + [-1] * (ARGUMENTS - len(args))
        return {**scene, "arguments": torch.tensor([slots])}

    def refines(self, action_name: str) -> bool:
        """Whether the located arguments of this action are refined (`refine`, `refine_actions`)."""
        return (self.locator is not None and self.refine is not None
                and (self.refine_actions is None or action_name in self.refine_actions))

    @property
    def needs_types(self) -> bool:
        """Whether `predict` reads the objects' PDDL types: refinement that asks standing types to stand."""
        return self.locator is not None and self.refine is not None and self.refine.stand > 0

    def _locate(self, observation, args: list[str], references: Mapping[str, np.ndarray], refine: bool = False,
                types: Mapping[str, str] | None = None):
        """(the policy's scene, where the locator puts its slots (1, slots, 3)): the locator sees
        every object it has a reference of, so the others tell it which one each argument is
        (docs/policy/locator_errors.md); one set of images when both read the same ones; `types`: the
        objects' PDDL types, for the refinement (`RefineConfig.stand`)."""
        c = self.locator.config
        everything = list(references)
        seen = from_observation(observation, everything, references, c.size, c.cameras)
        position = self.locator.encode({k: v.to(self.device) for k, v in seen.items()})["position"]
        if refine:
            position = self._refined(observation, everything, references, position, types)
        if self.net.config.whole_scene:
            same = c.size == self.net.size and tuple(c.cameras) == self.net.cameras
            scene = self._with_arguments(seen, everything, args) if same else self._scene(observation, args, references)
            return scene, position
        take = [everything.index(a) for a in args]
        if c.size == self.net.size and tuple(c.cameras) == self.net.cameras:
            scene = {**seen, "references": seen["references"][:, take], "count": torch.tensor([len(args)])}
        else:
            scene = from_observation(observation, args, references, self.net.size, self.net.cameras)
        return scene, position[:, take]

    def _refined(self, observation, names: list[str], references: Mapping[str, np.ndarray],
                 position: torch.Tensor, types: Mapping[str, str] | None = None) -> torch.Tensor:
        """The locator's positions (1, n, 3) refined from its cameras' full-resolution frames (`grounding.refine`;
        with every object's kind given, standing types are asked to stand, `RefineConfig.stand`)."""
        from grounding.refine import refine_observation
        refs = np.stack([np.asarray(references[n], np.uint8) for n in names])
        known = [types[n] for n in names] if types is not None and all(n in types for n in names) else None
        out = refine_observation(observation, self.locator.config.cameras, refs,
                                 position[0].double().cpu().numpy(), self.refine, known).centres
        return torch.as_tensor(out, dtype=position.dtype, device=position.device)[None]

    @torch.no_grad()
    def predict(self, observation, action: Action, references: Mapping[str, np.ndarray], step: int,
                types: Mapping[str, str] | None = None) -> Prediction:
        """The next keypoint (`KeypointPolicy`); `types`: the objects' PDDL types where known (`needs_types`)."""
        if observation is None:
            raise ValueError("the learned policy needs an observation (images)")
        names = actions()
        if action.name not in names:
            raise ValueError(f"the policy knows no action {action.name!r}")
        args = list(action.args[:ARGUMENTS])
        if not args:
            raise ValueError(f"{action}: the policy needs an argument to act on")
        missing = [a for a in args if a not in references]
        if missing:
            raise ValueError(f"{action}: no reference image of {', '.join(missing)}")
        located = None
        if self.locator is None:
            scene = self._scene(observation, args, references)
        else:
            scene, located = self._locate(observation, args, references, self.refines(action.name), types)
        out = self.net({k: v.to(self.device) for k, v in scene.items()},
                       torch.tensor([names.index(action.name)], device=self.device),
                       torch.tensor([int(step)], device=self.device), located)
        R = out["rotation"][0].double().cpu().numpy()
        keypoint = Keypoint(out["position"][0].double().cpu().numpy(), matrix_to_quaternion(R),
                            bool(out["gripper"][0] > 0))
        done = float(torch.sigmoid(out["done"][0]))
        if self.fine is not None and self.fine.corrects(action.name, step):
            keypoint = self.fine.correct(observation, action.name, [references[a] for a in args], keypoint, step)
        return Prediction(keypoint, done)


def load_policy(path: str | Path, device: str = "cpu", fine: str | Path | None = None,
                locator: str | Path | None = None, refine="default",
                refine_actions: tuple[str, ...] | None = REFINED_ACTIONS) -> LearnedPolicy:
    """A `LearnedPolicy` from a checkpoint of `python -m policy.train`, with the fine stage of
    checkpoint `fine` and the arguments located by grounding checkpoint `locator` when given, its
    positions refined by `refine` (a `grounding.refine.RefineConfig`; "default": its defaults with `stand`
    `RISE`; None: never) for `refine_actions` (None: every action) (DatasetError naming a bad file)."""
    if isinstance(refine, str) and refine == "default":      # grounding.refine's own, standing types asked to stand
        from grounding.refine import RefineConfig
        refine = RefineConfig(stand=RISE)
    refine_actions = checked_actions(refine_actions)
    from policy.model import load_checkpoint
    net, _ = load_checkpoint(path, device)
    stage = None
    if fine is not None:
        from policy.fine import load_fine
        stage = load_fine(fine, device)
    grounder = None
    if locator is not None:
        from grounding.models import load_checkpoint as load_grounder_checkpoint
        grounder, _ = load_grounder_checkpoint(locator, device)
    try:
        return LearnedPolicy(net, device, stage, grounder, refine, refine_actions)
    except ValueError as err:          # a locator that does not locate, named
        raise DatasetError(f"{locator}: {err}") from None

"""`LearnedGrounder`: a trained grounding model behind the loop's grounder interface.

    grounder = load_grounder("grounding/checkpoints/grounder.safetensors")
    probabilities = grounder.ground(observation, objects, references)   # {Atom: p} for every candidate

One forward pass grounds a whole state. It sees only the observation (images, calibration, joint
state) and the reference images: there is no parameter for masks, poses or true atoms. The state is
then made consistent with the domain's definitions (`grounding.consistency.DEFAULT_RULES` by default,
left/right/front/behind read off where the model located each object, those centres first refined
from the cameras' full-resolution depth and colour by `grounding.refine` (`refine=None`: as located);
`rules=()` gives the model's own probabilities). Before the rules, a parts head (`grounding.parts_head`,
the file beside the checkpoint when there is one) revises the probabilities of the predicates it knows
from the shapes of the refined colour parts.
"""
from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
import torch

from grounding.atoms import atom_rows
from grounding.consistency import DEFAULT_RULES, arrays, atoms_of, consistent
from grounding.inputs import from_observation
from grounding.contents import ContentsConfig, read_contents
from grounding.refine import RefineConfig, observation_points, refine_parts
from planner import Atom


class LearnedGrounder:
    name = "learned"
    needs_observation = True

    def __init__(self, model, device: str = "cpu", rules: Sequence[str] = DEFAULT_RULES,
                 refine: RefineConfig | None = RefineConfig(), head=None,
                 contents: ContentsConfig | None = ContentsConfig()):
        self.model = model.eval()
        self.device = device
        self.rules = tuple(rules)
        self.refine = refine
        self.head = head                        # a grounding.parts_head.PartsHead (needs `refine`) or None
        self.positions: dict[str, np.ndarray] = {}   # the last grounding's object centres (world m)
        self.unseen: frozenset[str] = frozenset()     # the last grounding's objects the cameras did not find
        self.unread: frozenset[Atom] = frozenset()    # and its atoms no camera saw (a cup's `empty`, its floor unseen)
        self.contents = contents                # reads deep containers' floors (`grounding.contents`; needs `refine`)
        if head is not None and refine is None:
            raise ValueError("a parts head reads the refined parts: give a RefineConfig")
        consistent({}, self.rules)              # an unknown rule fails here, not at the first grounding

    def inputs(self, observation, objects: Mapping[str, str], references: Mapping[str, np.ndarray]):
        """The model's inputs for every candidate atom of `objects`: (atoms, rows (1, A, 3), scene tensors),
        on the grounder's device."""
        from sim.predicates import all_ground_atoms
        if observation is None:
            raise ValueError("the learned grounder needs an observation (images)")
        names = list(objects)
        missing = [n for n in names if n not in references]
        if missing:
            raise ValueError(f"no reference image of {', '.join(missing)}")
        c = self.model.config
        atoms = all_ground_atoms(objects)
        rows = atom_rows(atoms, names, c.converse)[None].to(self.device)
        scene = {k: v.to(self.device) for k, v in
                 from_observation(observation, names, references, c.size, c.cameras).items()}
        return atoms, rows, scene

    def ground(self, observation, objects: Mapping[str, str], references: Mapping[str, np.ndarray]) -> dict[Atom, float]:
        return self.ground_parts(observation, objects, references)[0]

    @torch.no_grad()
    def ground_parts(self, observation, objects: Mapping[str, str], references: Mapping[str, np.ndarray]):
        """`ground`'s probabilities and the `grounding.refine.Parts` they were revised with (objects in the
        order of `objects`; None where nothing was refined: no refinement, or neither rules nor head)."""
        names = list(objects)
        atoms, rows, scene = self.inputs(observation, objects, references)
        logits, located = self.model(scene, rows)
        p = torch.sigmoid(logits[0]).cpu().numpy()
        out = {a: float(x) for a, x in zip(atoms, p)}
        positions = None if located is None else located[0, :len(names)].cpu().numpy()
        extents = parts = None
        self.unread = frozenset()
        if positions is not None and self.refine is not None and (self.rules or self.head is not None):
            points, colours = self.points(observation)
            parts = self.refined(observation, names, references, positions, [objects[n] for n in names],
                                 (points, colours))
            positions, extents = parts.centres, parts.extents
            if self.head is not None:
                out = self.head.revise_state(out, {n: objects[n] for n in names}, parts)
            if self.contents is not None:
                out, self.unread = self.read_floors(out, objects, references, parts, points, colours)
        self.positions = {} if positions is None else {n: np.asarray(c, float) for n, c in zip(names, positions)}
        self.unseen = frozenset() if parts is None else unseen(parts, names, [objects[n] for n in names], self.refine)
        if self.rules:
            out = atoms_of(consistent(arrays(out, names), self.rules, positions, extents=extents), atoms, names)
        return out, parts

    def points(self, observation) -> tuple[np.ndarray, np.ndarray]:
        """The model's cameras' world points and colours (`grounding.refine.observation_points`)."""
        return observation_points(observation, self.model.config.cameras)

    def refined(self, observation, names: Sequence[str], references: Mapping[str, np.ndarray],
                located: np.ndarray, types: Sequence[str] | None = None, points=None):
        """`grounding.refine.Parts` of the located centres (n, 3), refined from the model's cameras at their
        own resolution (`types`: the objects' types, for `RefineConfig.skip_types`; `points`: `points(observation)`
        when already lifted)."""
        refs = np.stack([np.asarray(references[n], np.uint8) for n in names])
        points, colours = self.points(observation) if points is None else points
        return refine_parts(points, colours, refs, located, self.refine, types)

    def read_floors(self, probabilities: dict[Atom, float], objects: Mapping[str, str],
                    references: Mapping[str, np.ndarray], parts, points: np.ndarray, colours: np.ndarray):
        """(`probabilities` with `empty` of each container of `contents.types` set where a camera sees its floor,
        the `empty` atoms of those whose floor no camera sees): `grounding.contents`."""
        out, unread = dict(probabilities), set()
        for i, (name, typ) in enumerate(objects.items()):
            atom = Atom("empty", name)
            if typ not in self.contents.types or atom not in out:
                continue
            r = read_contents(points, colours, np.asarray(references[name], np.uint8), parts.centres[i],
                              float(parts.table), self.contents, self.refine)
            if r.verdict is None:
                unread.add(atom)
            else:
                out[atom] = self.contents.p_empty if r.verdict == "empty" else self.contents.p_full
        return out, frozenset(unread)


def unseen(parts, names: Sequence[str], types: Sequence[str], refine: RefineConfig) -> frozenset[str]:
    """The objects whose colour part the refinement did not find (`grounding.refine.Parts`; kinds it leaves as
    located: no part measured at all): their atoms are read from the model's guess of where they are, which is
    then often wrong (docs/grounding/chain_states.md)."""
    found = np.isfinite(parts.extents[:, 0, 0])
    measured = np.isfinite(parts.shapes[:, 0])
    return frozenset(n for n, t, f, m in zip(names, types, found, measured)
                     if not (m if t in refine.skip_types else f))


def load_grounder(checkpoint: str | Path, rules: Sequence[str] = DEFAULT_RULES,
                  refine: RefineConfig | None | str = "head", head: str | Path | None = "beside") -> LearnedGrounder:
    """A `LearnedGrounder` from a checkpoint of `python -m grounding.train` (safetensors, no pickles),
    applying the consistency `rules` to its centres refined by `refine` ("head": the refinement the head
    was fitted on, `RefineConfig()` without a head; None: as located); `head`: a parts head file fitted
    to this checkpoint, "beside" (`grounding.parts_head.head_path`, where one lies; with `refine`) or None."""
    from grounding import parts_head
    from grounding.models import load_checkpoint
    device = "cuda" if torch.cuda.is_available() else "cpu"
    model, _ = load_checkpoint(checkpoint, device)
    if head == "beside":
        beside = parts_head.head_path(checkpoint)
        head = beside if refine is not None and beside.is_file() else None
    head = None if head is None else parts_head.load(head, checkpoint)
    if isinstance(refine, str):
        if refine != "head":
            raise ValueError(f"load_grounder: refine is a RefineConfig, None or 'head', not {refine!r}")
        refine = RefineConfig() if head is None else head.refine
    return LearnedGrounder(model, device, rules, refine, head)

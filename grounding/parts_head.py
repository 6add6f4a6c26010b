"""The parts head: a small network that revises some of the grounder's atom probabilities from what
`grounding.refine` saw of each argument's colour part.

The grounder decides from 64-px frames; the refinement already finds each object's colour part in the
cameras' own 128-px depth and colour (`grounding.refine.Parts.shapes`: its box, its heights above the
table plane, its size). Those heights are what several predicates are about: a pressed button's cap
stands 1.2 cm lower than a raised one (`open`), a block on another starts where the other ends (`on`,
`above`, `clear`, `ground`), which a 64-px frame barely resolves. The head reads, for each atom of its
predicates, the grounder's logit, the predicate, and for each argument its part's shape, where the
grounder located it and its PDDL type, plus for pairs how the two parts stand to each other; it adds a
correction to the logit (`PartsHead.forward`).
It is fitted after the grounder, on a split of its own (`python -m grounding.train.fit_head`), on parts
found by one `grounding.refine.RefineConfig`, which it keeps (`PartsHead.refine`): the grounder refines
with the same one.

It sees only the grounder's outputs and the refinement's measurements (images, calibration, reference
images, the objects' PDDL types): no masks, no poses. `grounding.grounder.load_grounder` uses the head
saved beside a checkpoint (`head_path`), which must have been fitted to that checkpoint (its sha256 is
in the head's metadata).
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Mapping

import numpy as np
import torch
from torch import nn

from common.checkpoints import CheckpointError
from grounding.refine import SHAPE_FIELDS

FORMAT = "tampil-parts-head"


PREDICATES = ("open", "on", "above", "clear", "ground", "holding", "empty", "in")
"""The predicates the head revises by default: the ones about heights, contact and containment (`in` too: fitted on
a split with random compositions, which put objects in bowls, drawers and racks, it lifts in's F1 on validation
compositions from 0.55 to 0.96, docs/grounding/chain_states.md); left/right/front/behind are read off the refined
centres by `grounding.consistency`'s geometry rule."""


_OBJECT = ("found", "high", "low", "top", "bottom", "width_x", "width_y", "log_points", "above_table",
           "located_height", "shift")


_PAIR = ("both_found", "low_minus_high", "bottom_minus_top", "distance", "outside_second", "outside_first")


@lru_cache(maxsize=1)
def types() -> tuple[str, ...]:
    """The tabletop domain's object types that no other type derives from (each argument's one-hot)."""
    from planner.pddl import load_domain
    declared = load_domain("tabletop").types
    parents = set(declared.values())
    return tuple(sorted(t for t in declared if t not in parents and t != "object"))


@dataclass(frozen=True)
class HeadConfig:
    predicates: tuple[str, ...] = PREDICATES
    hidden: int = 128
    members: int = 5          # networks fitted from different seeds, their corrections averaged
    epochs: int = 30
    batch: int = 512
    lr: float = 1e-3
    weight_decay: float = 1e-3
    seed: int = 0

    def __post_init__(self):
        from grounding.atoms import predicates
        unknown = [p for p in self.predicates if p not in predicates()]
        if unknown or not self.predicates:
            raise ValueError(f"HeadConfig.predicates: unknown {unknown}; known: {', '.join(predicates())}")
        if min(self.hidden, self.members, self.epochs, self.batch) < 1 or not self.lr > 0 or self.weight_decay < 0:
            raise ValueError("HeadConfig: hidden, members, epochs and batch at least 1, lr positive, weight_decay >= 0")

    @property
    def width(self) -> int:
        """Features a row: logit, predicate one-hot, two arguments, the pair."""
        return 1 + len(self.predicates) + 2 * (len(_OBJECT) + len(types())) + len(_PAIR)


def features(config: HeadConfig, p: np.ndarray, predicate: np.ndarray, args: np.ndarray, shapes: np.ndarray,
             located_height: np.ndarray, type_ids: np.ndarray) -> np.ndarray:
    """(A, config.width) float32 rows: `p` (A,) the grounder's probabilities, `predicate` (A,) indices into
    `config.predicates`, `args` (A, 2) object slots (-1: none); per object slot: `shapes` (n,
    len(SHAPE_FIELDS)) (`grounding.refine.Parts`, NaN where no part), `located_height` (n,) the located
    centre's height above the table (m), `type_ids` (n,) indices into `types()`."""
    f = {k: i for i, k in enumerate(SHAPE_FIELDS)}
    p = np.clip(np.asarray(p, np.float64), 1e-4, 1 - 1e-4)
    A, T = len(p), len(types())
    found = np.isfinite(shapes[:, f["x_lo"]])
    s = np.nan_to_num(shapes)
    obj = np.zeros((len(shapes), len(_OBJECT) + T))
    obj[:, :len(_OBJECT)] = np.stack([
        found, s[:, f["high"]], s[:, f["low"]], s[:, f["top"]], s[:, f["bottom"]],
        s[:, f["x_hi"]] - s[:, f["x_lo"]], s[:, f["y_hi"]] - s[:, f["y_lo"]], s[:, f["log_points"]],
        s[:, f["above_table"]], np.nan_to_num(located_height), s[:, f["shift"]]], 1)
    obj[np.arange(len(shapes)), len(_OBJECT) + np.asarray(type_ids, int)] = 1.0
    obj = np.vstack([obj, np.zeros((1, obj.shape[1]))])         # slot -1: a missing argument, zero-filled
    a, b = np.asarray(args, int)[:, 0], np.asarray(args, int)[:, 1]
    mid = np.stack([(s[:, f["x_lo"]] + s[:, f["x_hi"]]) / 2, (s[:, f["y_lo"]] + s[:, f["y_hi"]]) / 2], 1)
    half = np.stack([s[:, f["x_hi"]] - s[:, f["x_lo"]], s[:, f["y_hi"]] - s[:, f["y_lo"]]], 1) / 2
    pair = np.zeros((A, len(_PAIR)))
    both = (a >= 0) & (b >= 0)
    both[both] = found[a[both]] & found[b[both]]
    i, j = a[both], b[both]
    pair[both, 0] = 1.0
    pair[both, 1] = s[i, f["low"]] - s[j, f["high"]]
    pair[both, 2] = s[i, f["bottom"]] - s[j, f["top"]]
    pair[both, 3] = np.linalg.norm(mid[i] - mid[j], axis=1)
    pair[both, 4] = (np.abs(mid[i] - mid[j]) - half[j]).max(1)
    pair[both, 5] = (np.abs(mid[j] - mid[i]) - half[i]).max(1)
    onehot = np.zeros((A, len(config.predicates)))
    onehot[np.arange(A), np.asarray(predicate, int)] = 1.0
    x = np.hstack([np.log(p / (1 - p))[:, None], onehot, obj[a], obj[b], pair])
    return x.astype(np.float32)


class PartsHead(nn.Module):
    """logit(p) + the mean of `config.members` MLPs of the standardised features: the grounder's logit
    corrected (`features`' rows). `refine`: the refinement whose parts it was fitted on."""

    def __init__(self, config: HeadConfig = HeadConfig(), refine=None):
        super().__init__()
        from grounding.refine import RefineConfig
        self.config = config
        self.refine = RefineConfig() if refine is None else refine
        h = config.hidden
        self.members = nn.ModuleList(
            nn.Sequential(nn.Linear(config.width, h), nn.ReLU(), nn.Linear(h, h), nn.ReLU(), nn.Linear(h, 1))
            for _ in range(config.members))
        self.register_buffer("mean", torch.zeros(config.width))
        self.register_buffer("scale", torch.ones(config.width))

    def correction(self, x: torch.Tensor, member: int | None = None) -> torch.Tensor:
        """The logit correction of rows `x`: one member's, or (None) the members' mean."""
        z = (x - self.mean) / self.scale
        nets = self.members if member is None else [self.members[member]]
        return torch.stack([net(z).squeeze(-1) for net in nets]).mean(0)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x[:, 0] + self.correction(x)

    @torch.no_grad()
    def probabilities(self, x: np.ndarray) -> np.ndarray:
        return torch.sigmoid(self(torch.as_tensor(x, dtype=torch.float32))).numpy() if len(x) else np.zeros(0)

    def revise_state(self, probabilities: Mapping, objects: Mapping[str, str], parts) -> dict:
        """{Atom: p} of one observation with this head's predicates revised: `objects` name -> PDDL type
        in slot order, `parts` the `grounding.refine.Parts` of the grounder's located centres."""
        names = list(objects)
        slot = {n: i for i, n in enumerate(names)}
        which = [a for a in probabilities if a.name in self.config.predicates]
        if not which:
            return dict(probabilities)
        pred = np.array([self.config.predicates.index(a.name) for a in which])
        args = np.array([[slot[x] for x in a.args] + [-1] * (2 - len(a.args)) for a in which])
        unknown = sorted({objects[n] for n in names} - set(types()))
        if unknown:
            raise ValueError(f"parts head: object type(s) {', '.join(unknown)} not among the domain's {', '.join(types())}")
        type_ids = np.array([types().index(objects[n]) for n in names])
        x = features(self.config, np.array([probabilities[a] for a in which]), pred, args, parts.shapes,
                     parts.centres[:, 2] - parts.table, type_ids)
        return {**probabilities, **dict(zip(which, map(float, self.probabilities(x))))}


def sha256_16(path: str | Path) -> str:
    from common.checkpoints import sha256_file
    return sha256_file(path)[:16]


def head_path(checkpoint: str | Path) -> Path:
    """Where the head of grounder `checkpoint` lies: beside it, `NAME.head.safetensors`."""
    checkpoint = Path(checkpoint)
    return checkpoint.with_name(checkpoint.stem + ".head.safetensors")


def refine_config(fields: Mapping) -> "RefineConfig":
    """The `RefineConfig` of a head's saved refinement fields (JSON: lists become tuples; missing fields
    take the defaults)."""
    from grounding.refine import RefineConfig
    return RefineConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in dict(fields).items()})


def load(path: str | Path, grounder: str | Path | None = None) -> PartsHead:
    """A head from `path` (CheckpointError naming the file when it is not one, or, with `grounder`, when it
    was fitted to another grounder checkpoint)."""
    from common import checkpoints
    state, meta = checkpoints.read(path, what="parts head")
    if meta.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a tampil parts head (metadata {sorted(meta)})")
    try:
        raw = json.loads(meta["config"])
        config = HeadConfig(**{**raw, "predicates": tuple(raw["predicates"])})
        head = PartsHead(config)
        head.load_state_dict(state)
    except (KeyError, TypeError, ValueError, RuntimeError) as err:
        raise CheckpointError(f"{path}: a parts head whose config or weights do not fit: {err}") from None
    extra = json.loads(meta.get("extra", "{}"))
    try:
        head.refine = refine_config(extra.get("refine", {}))
    except (TypeError, ValueError) as err:
        raise CheckpointError(f"{path}: its refinement settings do not fit grounding.refine.RefineConfig: {err}") from None
    fitted_to = extra.get("grounder_sha256_16")
    if grounder is not None and fitted_to != sha256_16(grounder):
        raise CheckpointError(f"{path}: fitted to grounder sha256 {fitted_to}, not to {grounder} ({sha256_16(grounder)})")
    return head.eval()

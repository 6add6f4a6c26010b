"""How long the learned grounder takes to ground a whole state on this CPU: `LearnedGrounder.ground`
(every candidate atom of a scene, one forward pass, the domain's rules) on a live observation (the
dataset's cameras, rendered once), with the located centres refined from the full-resolution frames and
the parts head beside the checkpoint (`grounding.refine`, `grounding.parts_head`: what `--grounding learned`
does), refined only, and as located; and, for the ablation, the thesis's decoding: the whole network
run once per candidate atom (`PerAtom`, `--per-atom-repeats`); median and 90th percentile over
repeats, one thread by default; rendering the observation is not counted.

    python benchmarks/grounding_latency.py [--checkpoint grounding/checkpoints/grounder.safetensors] \\
        [--kinds block,block,block,cup,bowl,lid] [--repeats 30] [--per-atom-repeats 3] [--threads 1] [--out FILE.md]
"""
from __future__ import annotations

from grounding import DEFAULT_CHECKPOINT

from common.cli import command_parser

from common.report import fail

import shlex
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def timings(grounder, observation, objects, references, repeats: int) -> np.ndarray:
    """Milliseconds of `repeats` calls of grounder.ground (after one warm-up call)."""
    grounder.ground(observation, objects, references)
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        grounder.ground(observation, objects, references)
        out.append(1000 * (time.perf_counter() - t0))
    return np.asarray(out)


class PerAtom:
    """The thesis's way of grounding a state: one forward pass of the whole network per candidate atom
    (the model's own probabilities, as located, no rules): what decoding every atom from one encoding saves."""

    def __init__(self, grounder):
        self.grounder = grounder

    @torch.no_grad()
    def ground(self, observation, objects, references):
        atoms, rows, scene = self.grounder.inputs(observation, objects, references)
        model = self.grounder.model
        return {a: float(torch.sigmoid(model(scene, rows[:, i:i + 1])[0][0, 0])) for i, a in enumerate(atoms)}


def main(argv: list[str] | None = None) -> int:
    ap = command_parser(__doc__)
    ap.add_argument("--checkpoint", default=str(DEFAULT_CHECKPOINT))
    ap.add_argument("--kinds", default="block,block,block,cup,bowl,lid", help="the scene's objects (sim.scene.random_scene)")
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--per-atom-repeats", type=int, default=3,
                    help="repeats of the one-pass-per-atom row (each call is one pass per atom; 0: no such row)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", help="also write the Markdown table here")
    args = ap.parse_args(argv)
    from grounding.grounder import load_grounder
    from sim.cameras import CameraConfig
    from sim.dataset import DatasetError
    from sim.predicates import all_ground_atoms
    from sim.references import canonical_views
    from sim.scene import random_scene
    from sim.world import World, WorldConfig
    torch.set_num_threads(args.threads)
    try:
        if args.repeats < 1 or args.per_atom_repeats < 0:
            raise ValueError("--repeats: at least 1; --per-atom-repeats: at least 0")
        kinds = tuple(k for k in args.kinds.split(",") if k)
        scene = random_scene(args.seed, kinds)
        rows = [("refined + parts head (what --grounding learned does)", load_grounder(args.checkpoint), args.repeats),
                ("refined", load_grounder(args.checkpoint, head=None), args.repeats),
                ("as located", load_grounder(args.checkpoint, refine=None), args.repeats)]
        if rows[0][1].head is None:                  # no head beside this checkpoint
            rows = rows[1:]
        if args.per_atom_repeats:
            rows.append(("one forward pass per atom (the thesis's decoding), as located, no rules",
                         PerAtom(rows[-1][1]), args.per_atom_repeats))
    except (DatasetError, OSError, ValueError) as err:
        return fail(err)
    obs = World(scene, WorldConfig(cameras=CameraConfig())).observe()
    objects = {o.name: o.pddl_type for o in scene.objects}
    refs = dict(canonical_views(scene))
    atoms = len(all_ground_atoms(objects))
    command = "python benchmarks/grounding_latency.py " + " ".join(shlex.quote(a) for a in (argv if argv is not None else sys.argv[1:]))
    lines = [f"# Grounding latency: a whole state of {len(objects)} objects ({atoms} atoms)", "",
             f"`{args.checkpoint}`, {args.threads} thread(s), {args.repeats} repeats "
             f"({args.per_atom_repeats} for one pass per atom), cameras "
             f"{', '.join(obs.cameras)} at {next(iter(obs.cameras.values())).rgb.shape[0]} px. Issue 9: at most 50 ms.", "",
             f"Regenerate: `{command}`", "", "| grounder | median (ms) | p90 (ms) |", "|---|---|---|"]
    for label, grounder, repeats in rows:
        t = timings(grounder, obs, objects, refs, repeats)
        lines.append(f"| {label} | {np.median(t):.1f} | {np.percentile(t, 90):.1f} |")
        print(lines[-1], flush=True)
    if args.out:
        from common.files import atomic_write_text
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(out, "\n".join(lines) + "\n")
        print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Where the policy's locator puts every object at the start of a task's episodes, as located, refined
as located and refined asking standing and flat types for their height (`grounding.refine.RefineConfig.stand`).

    python experiments/locator_stand.py [--task slide_block_to_target] [--trials 290] [--seed-base 5000000] \\
        [--locator policy/checkpoints/locator.safetensors] [--far 0.05] [--out FILE.md]

Each trial is the start of an episode of `--task` on seed `policy.evaluate.trial_seed(base, trial, 0)` (the seeds
`policy.evaluate`'s trials of the task's first action use), rendered with the dataset's cameras. The grounder of
`--locator`, shown every object (`policy.learned`'s locator), locates them; each centre is then refined from the
cameras' 128-px frames without and with `stand` (`grounding.refine.RISE`, the problem's PDDL types given). The error
is horizontal, against the simulator's pose (scoring only): per PDDL type, median, 90th percentile and how many are
more than `--far` off, then every object more than `--far` off in some column.
"""
from __future__ import annotations

from policy import DEFAULT_LOCATOR

from common.cli import command_parser

from common.report import command_line, publish

from common.seeds import VALIDATION
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

LOCATOR = str(DEFAULT_LOCATOR)
COLUMNS = ("located", "refined", "refined, standing and flat types asked")


def trial_errors(locator, task: str, seed: int) -> list[dict]:
    """Every object of the episode's start: its name, type, colour and horizontal error (m) per `COLUMNS`."""
    import torch

    from grounding.inputs import from_observation
    from grounding.refine import RefineConfig, refine_observation
    from grounding.refine import RISE
    from sim.generate import start_episode
    from sim.references import canonical_views
    start = start_episode(task, seed)
    refs = dict(canonical_views(start.scene, seed=seed))
    obs, names, c = start.world.observe(), list(refs), locator.config
    with torch.no_grad():
        located = locator.encode(from_observation(obs, names, refs, c.size, c.cameras))["position"][0]
    located = located.double().cpu().numpy()
    images = np.stack([refs[n] for n in names])
    types = {o.name: o.pddl_type for o in start.scene.objects}
    centres = [located,
               refine_observation(obs, c.cameras, images, located, RefineConfig()).centres,
               refine_observation(obs, c.cameras, images, located, RefineConfig(stand=RISE),
                                  [types[n] for n in names]).centres]
    snapshot = start.world.snapshot()
    colours = {o.name: o.color for o in start.scene.objects}
    return [{"name": n, "kind": types[n], "colour": colours[n],
             "errors": [float(np.linalg.norm(x[i, :2] - snapshot.objects[n].position[:2])) for x in centres]}
            for i, n in enumerate(names)]


def markdown(trials: list[tuple[int, int, list[dict]]], far: float, command: str, task: str) -> str:
    rows = [(t, s, o) for t, s, objects in trials for o in objects]
    lines = [f"# Where the policy's locator puts the objects of {task} at its episodes' start", "",
             f"Regenerate: `{command}`", "",
             f"{len(trials)} episode starts, {len(rows)} objects; horizontal error against the simulator's pose (cm). "
             "Columns: the grounder's located centre; refined from the 128-px frames "
             "(`RefineConfig()`); refined asking standing types to stand and flat ones to lie "
             "(`RefineConfig(stand=grounding.refine.RISE)` with the PDDL types, the policy's default).", "",
             "| type | objects | " + " | ".join(f"{c}: median / p90 / more than {100 * far:g} cm off"
                                                for c in COLUMNS) + " |",
             "|---|---|" + "---|" * len(COLUMNS)]
    for kind in sorted({o["kind"] for _, _, o in rows}):
        e = np.array([o["errors"] for _, _, o in rows if o["kind"] == kind]) * 100
        cells = [f"{np.median(e[:, k]):.1f} / {np.percentile(e[:, k], 90):.1f} / {int((e[:, k] > 100 * far).sum())}"
                 for k in range(len(COLUMNS))]
        lines.append(f"| {kind} | {len(e)} | " + " | ".join(cells) + " |")
    off = [(t, s, o) for t, s, o in rows if max(o["errors"]) > far]
    lines += ["", f"Objects more than {100 * far:g} cm off in some column (trial, seed: object, colour: "
              f"{', '.join(COLUMNS)}, cm):", ""]
    lines += [f"- {t} ({s:,}): {o['name']} ({o['kind']}), {o['colour']}: "
              + ", ".join(f"{100 * x:.1f}" for x in o["errors"]) for t, s, o in off] or ["- none"]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = command_parser(__doc__)
    ap.add_argument("--task", default="slide_block_to_target")
    ap.add_argument("--trials", type=int, default=290)
    ap.add_argument("--seed-base", type=int, default=VALIDATION)
    ap.add_argument("--locator", default=LOCATOR)
    ap.add_argument("--far", type=float, default=0.05, help="m: objects further off are listed")
    ap.add_argument("--out", help="write the Markdown here (default: print it)")
    args = ap.parse_args(argv)
    from sim.tasks import TASKS
    if args.task not in TASKS or args.trials < 1 or not args.far > 0:
        print(f"error: --task one of {', '.join(TASKS)}; --trials at least 1; --far > 0", file=sys.stderr)
        return 2
    if not Path(args.locator).is_file():
        print(f"error: --locator {args.locator}: no such file", file=sys.stderr)
        return 2
    import torch
    from tqdm import tqdm

    from grounding.models import load_checkpoint
    from policy.evaluate.trials import quiet_drake, trial_seed
    from sim.motion import MotionFailure
    torch.set_num_threads(1)
    quiet_drake()
    locator, _ = load_checkpoint(args.locator, "cpu")
    trials = []
    for i in tqdm(range(args.trials), desc="episode starts", mininterval=5):
        seed = trial_seed(args.seed_base, i, 0)
        try:
            trials.append((i, seed, trial_errors(locator.eval(), args.task, seed)))
        except MotionFailure:
            continue                                     # no scene on this seed: policy.evaluate takes the next
    command = command_line(__file__, argv)
    text = markdown(trials, args.far, command, args.task)
    return publish(text, args.out)


if __name__ == "__main__":
    sys.exit(main())

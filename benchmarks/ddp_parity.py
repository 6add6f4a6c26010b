"""Data-parallel grounder training against one process: the loss curve, the checkpoint, a resume at another N.

    python benchmarks/ddp_parity.py --data data/cache/demos-train-64-220 [--steps 200] [--every 20]
        [--model pertamp] [--out runs/ddp-parity] [--page docs/ddp_parity.md]

Four runs of `grounding.train` on the same frame cache, each `--steps` steps with the trainer's global batch:
1. one process, 2 torch threads, seed 0;
2. `torchrun --nproc-per-node 2` (gloo, 1 thread a process), seed 0: each process trains on half of the same
   global batch;
3. the same seed at N=2, stopped (SIGTERM) once its checkpoint passes half the steps, then resumed with `--resume`
   in one process to the end;
4. one process, seed 1: the noise yardstick (another draw of batches, augmentations and initial weights).
Compared: the training loss of each logged window (every `--every` steps) against run 1's; run 2's final checkpoint
is loaded by the single-process code (`grounding.models.load_checkpoint`) and scored on the same validation
observations. Writes the page (atomically) with its loss-curve plot beside it; exits 1 when the data-parallel run
is further from run 1 than the seed-1 run is, or a checkpoint does not load.
"""
from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from common.cli import command_parser  # noqa: E402
from common.report import command_line, publish  # noqa: E402


def train_cmd(args, out: Path, seed: int, nproc: int, resume: bool = False) -> list[str]:
    py = sys.executable
    head = ([str(Path(py).parent / "torchrun"), "--nproc-per-node", str(nproc), "--master-addr", "127.0.0.1",
             "--master-port", str(29500 + seed + 10 * nproc), "-m", "grounding.train"] if nproc > 1
            else [py, "-m", "grounding.train"])
    return head + ["--model", args.model, "--data", args.data, "--out", str(out), "--steps", str(args.steps),
                   "--eval-every", str(args.every), "--seed", str(seed), "--threads", "1" if nproc > 1 else "2",
                   "--minutes", "600", "--no-progress"] + ["--resume"] * resume


def losses(out: Path) -> dict[int, float]:
    with open(out / "log.csv") as f:
        return {int(r["step"]): float(r["loss"]) for r in csv.DictReader(f)}


def timed(cmd: list[str]) -> float:
    t = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t


def interrupted(cmd: list[str], out: Path, at: int) -> float:
    """Run `cmd` until OUT's log reaches step `at`, then SIGTERM its process group; seconds it ran."""
    t = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, start_new_session=True)
    while proc.poll() is None:
        if (out / "log.csv").is_file() and max(losses(out), default=0) >= at and (out / "last.opt.pt").is_file():
            time.sleep(2.0)    # the checkpoint of that step is written after its log line
            os.killpg(proc.pid, signal.SIGTERM)
            proc.wait()
            break
        time.sleep(0.5)
    return time.perf_counter() - t


def val_f1(checkpoint: Path, data: str, seed: int = 0) -> float:
    """Validation macro-F1 of a checkpoint loaded by the single-process code, on run 1's held-out observations."""
    import numpy as np
    from grounding.models import load_checkpoint
    from grounding.train.cache import open_caches
    from grounding.train.trainer import (Batches, TrainConfig, episode_observations, held_out_episodes, macro_f1,
                                         predict)
    model, _ = load_checkpoint(str(checkpoint), "cpu")
    cache = open_caches(data)
    cfg = TrainConfig(seed=seed)
    pool = episode_observations(cache, held_out_episodes(cache, cfg.val_fraction, cfg.seed))
    index = np.sort(np.random.default_rng([cfg.seed, 5]).choice(pool, min(cfg.val_observations, len(pool)),
                                                                replace=False))
    return macro_f1(*predict(model, Batches(cache, model.config.cameras, model.config.converse), index, "cpu"))[0]


def main(argv: list[str] | None = None) -> int:
    ap = command_parser(__doc__, prog="python benchmarks/ddp_parity.py")
    ap.add_argument("--data", required=True, help="a grounding frame cache (python -m grounding.train.cache)")
    ap.add_argument("--model", default="pertamp")
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--every", type=int, default=20, help="steps a logged loss window spans")
    ap.add_argument("--out", default="runs/ddp-parity")
    ap.add_argument("--page", default="docs/ddp_parity.md")
    args = ap.parse_args(argv)
    import shutil
    import numpy as np
    from grounding.train.trainer import TrainConfig
    out = Path(args.out)
    if out.exists():
        shutil.rmtree(out)
    runs = {"one process": (out / "single", 0), "torchrun N=2": (out / "ddp2", 0),
            "N=2, stopped, resumed at N=1": (out / "resumed", 0), "one process, seed 1": (out / "seed1", 1)}
    wall = {}
    wall["one process"] = timed(train_cmd(args, runs["one process"][0], 0, 1))
    wall["torchrun N=2"] = timed(train_cmd(args, runs["torchrun N=2"][0], 0, 2))
    half = args.steps // 2 // args.every * args.every
    resumed = runs["N=2, stopped, resumed at N=1"][0]
    first = interrupted(train_cmd(args, resumed, 0, 2), resumed, half)
    stopped_at = max(losses(resumed))
    wall["N=2, stopped, resumed at N=1"] = first + timed(train_cmd(args, resumed, 0, 1, resume=True))
    wall["one process, seed 1"] = timed(train_cmd(args, runs["one process, seed 1"][0], 1, 1))
    curves = {name: losses(path) for name, (path, _) in runs.items()}
    ref = curves["one process"]
    steps = sorted(ref)

    def gap(name: str) -> float:
        return float(np.mean([abs(curves[name][s] - ref[s]) for s in steps if s in curves[name]]))

    f1 = {name: val_f1(path / "last.safetensors", args.data, 0) for name, (path, _) in runs.items()}
    noise = gap("one process, seed 1")
    ok = gap("torchrun N=2") <= noise and gap("N=2, stopped, resumed at N=1") <= noise and \
        sorted(curves["N=2, stopped, resumed at N=1"]) == steps

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6.5, 3.6))
    for name, c in curves.items():
        ax.plot(sorted(c), [c[s] for s in sorted(c)], marker=".", label=name, lw=1.2)
    ax.axvline(stopped_at, color="gray", lw=0.6, ls="--")
    ax.set_xlabel("step")
    ax.set_ylabel(f"training loss (mean of {args.every} steps)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    plot = Path(args.page).with_suffix(".png")
    plot.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(plot, dpi=110)
    lines = ["# Data-parallel grounder training against one process", "",
             f"Regenerate: `{command_line(__file__, argv)}`", "",
             f"`grounding.train --model {args.model} --steps {args.steps}` on `{args.data}`, global batch the "
             f"trainer's; torchrun with gloo on {os.cpu_count()} CPU cores (1 thread a process), one process with 2 "
             f"threads. The stopped run was stopped at step {stopped_at} and resumed in one process. Loss gap: the "
             f"mean absolute difference of the logged window losses from the one-process run's; validation macro-F1 of "
             f"each last checkpoint loaded by the single-process code, on the same {TrainConfig.val_observations} held-out "
             "observations.", "",
             f"![loss curves]({plot.name})", "",
             "| run | loss gap | last loss | val macro-F1 | wall s |", "|---|---|---|---|---|"]
    for name in runs:
        lines.append(f"| {name} | {gap(name):.4f} | {curves[name][max(curves[name])]:.4f} | {f1[name]:.4f} | "
                     f"{wall[name]:.0f} |")
    lines += ["", "Within noise (each data-parallel gap at most the seed-1 gap): " + ("yes" if ok else "no")]
    publish("\n".join(lines) + "\n", args.page)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

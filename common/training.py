"""What every trainer shares: the run directory and its budget.

A run directory holds `last.safetensors` (written every evaluation, resumed from), `best.safetensors`
(the best by the trainer's validation measure), `last.opt.pt` (the optimiser and the sampling RNG, so
that a resumed run draws on as it would have) and `log.csv`. The budget is wall-clock minutes, or a
number of steps, or both (whichever ends first); the learning-rate schedule reads `progress`, the
share of the budget spent.
"""
from __future__ import annotations

import csv
import json
import time
from pathlib import Path

from common.files import atomic_torch_save


class Run:
    """One training run in `out` with a budget of `minutes` and at most `max_steps` steps; `threads`:
    torch's intra-op threads (None: torch's default); `resume`: continue from `last.safetensors` when
    there is one (`resuming`); `state`: the step, the best validation measure so far (`best` at the
    start) and the seconds spent, kept in the checkpoints' metadata. CUDA when present."""

    def __init__(self, out: str | Path, minutes: float, max_steps: int | None = None, threads: int | None = None,
                 resume: bool = False, best: float | None = None):
        import torch
        if threads:
            torch.set_num_threads(threads)
        self.out = Path(out)
        self.out.mkdir(parents=True, exist_ok=True)
        self.device = "cuda" if torch.cuda.is_available() else "cpu"
        self.last, self.best, self.opt_path = self.out / "last.safetensors", self.out / "best.safetensors", \
            self.out / "last.opt.pt"
        self.budget = minutes * 60.0
        self.max_steps = max_steps
        self.resuming = resume and self.last.is_file()
        self.state = {"step": 0, "best": best, "seconds": 0.0}
        self.t0 = time.perf_counter()

    def start(self, seconds: float = 0.0) -> None:
        """Start the clock, `seconds` of the budget already spent (a resumed run's)."""
        self.t0 = time.perf_counter() - seconds

    def seconds(self) -> float:
        return time.perf_counter() - self.t0

    def running(self, step: int) -> bool:
        """Whether budget is left at step `step`."""
        return self.seconds() < self.budget and (self.max_steps is None or step < self.max_steps)

    def progress(self, step: int) -> float:
        """The share of the budget spent at step `step` (time or steps, whichever is further)."""
        frac = self.seconds() / self.budget
        return frac if self.max_steps is None else max(frac, step / self.max_steps)

    def restore(self, opt, rng) -> bool:
        """Load the optimiser's and the RNG's state of the last checkpoint, when there is one."""
        if not self.opt_path.is_file():
            return False
        import torch
        saved = torch.load(self.opt_path, weights_only=True)
        opt.load_state_dict(saved["optimizer"])
        rng.bit_generator.state = json.loads(saved["rng"])
        return True

    def save_state(self, opt, rng) -> None:
        atomic_torch_save({"optimizer": opt.state_dict(), "rng": json.dumps(rng.bit_generator.state)}, self.opt_path)

    def log(self, header: list[str], resuming: bool):
        """(file, csv writer) of `log.csv` open for appending rows of `header`: a fresh log, or a resumed
        run's, whose rows are rewritten under `header` (blank where a column is new) if it had others."""
        path = self.out / "log.csv"
        rows = []
        if resuming and path.is_file():
            with open(path, newline="") as f:
                rows = list(csv.DictReader(f))
            with open(path, newline="") as f:
                same = next(csv.reader(f), None) == header
            if same:
                f = open(path, "a", newline="")
                return f, csv.writer(f)
        tmp = path.with_suffix(".csv.tmp")
        with open(tmp, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(header)
            w.writerows([[r.get(k, "") for k in header] for r in rows])
        tmp.replace(path)
        f = open(path, "a", newline="")
        return f, csv.writer(f)

    def bar(self, desc: str, step: int, progress: bool):
        from tqdm import tqdm
        return tqdm(total=self.max_steps, disable=not progress, desc=desc, initial=step)

"""What every trainer shares: the run directory, its budget, and data parallelism.

A run directory holds `last.safetensors` (written every evaluation, resumed from), `best.safetensors`
(the best by the trainer's validation measure), `last.opt.pt` (the optimiser and the sampling RNG, so
that a resumed run draws on as it would have) and `log.csv`. The budget is wall-clock minutes, or a
number of steps, or both (whichever ends first); the learning-rate schedule reads `progress`, the
share of the budget spent.

Data-parallel (`torchrun --nproc-per-node N -m <trainer> ... --steps S`): every process draws the
same global batch from the same RNG and trains on its `shard` (global batch / N observations), the
model wrapped by `wrap` in DistributedDataParallel, which averages the gradients: the same update as
one process on the whole batch. The budget is steps alone (a clock would stop the processes at
different steps), so the schedule, the batch and the checkpoints do not depend on N, and a run
resumes at any N. Only rank 0 (`main`) evaluates and writes. gloo on CPU, NCCL on CUDA.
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
        import os
        import torch
        if threads:
            torch.set_num_threads(threads)
        self.world = int(os.environ.get("WORLD_SIZE", "1"))
        self.rank = int(os.environ.get("RANK", "0"))
        local = int(os.environ.get("LOCAL_RANK", "0"))
        self.out = Path(out)
        self.out.mkdir(parents=True, exist_ok=True)
        self.device = f"cuda:{local}" if torch.cuda.is_available() and self.world > 1 else (
            "cuda" if torch.cuda.is_available() else "cpu")
        if self.world > 1:
            if max_steps is None:
                raise ValueError(f"data-parallel training ({self.world} processes) needs a step budget (--steps)")
            import torch.distributed as dist
            if not dist.is_initialized():
                if self.device.startswith("cuda"):
                    torch.cuda.set_device(local)
                dist.init_process_group("nccl" if self.device.startswith("cuda") else "gloo")
            minutes = float("inf")
        self.last, self.best, self.opt_path = self.out / "last.safetensors", self.out / "best.safetensors", \
            self.out / "last.opt.pt"
        self.budget = minutes * 60.0
        self.max_steps = max_steps
        self.resuming = resume and self.last.is_file()
        self.state = {"step": 0, "best": best, "seconds": 0.0}
        self.t0 = time.perf_counter()

    @property
    def main(self) -> bool:
        """Whether this process writes (rank 0; the only one without data parallelism)."""
        return self.rank == 0

    def shard(self, index, batch: int | None = None):
        """This process's share of a global batch of observation indices (all of it alone)."""
        if self.world == 1:
            return index
        if len(index) % self.world:
            raise ValueError(f"the global batch ({len(index)}) must divide among {self.world} processes")
        return index[self.rank::self.world]

    def seed(self, *parts: int) -> list[int]:
        """An RNG seed of `parts`, this process's own when data-parallel (augmentations differ per
        shard; one process keeps the seed it always had)."""
        return [*parts, self.rank] if self.world > 1 else list(parts)

    def wrap(self, model):
        """`model` in DistributedDataParallel when data-parallel, else itself."""
        if self.world == 1:
            return model
        from torch.nn.parallel import DistributedDataParallel
        return DistributedDataParallel(model, device_ids=[self.device] if self.device.startswith("cuda") else None)

    def mean(self, value):
        """The mean over the processes of a tensor (detached; itself alone). A loss divided by the
        mean of its per-process normaliser makes DDP's averaged gradient the whole batch's."""
        value = value.detach()
        if self.world == 1:
            return value
        import torch.distributed as dist
        out = value.clone()
        dist.all_reduce(out)
        return out / self.world

    @staticmethod
    def unwrap(model):
        return getattr(model, "module", model)

    def barrier(self) -> None:
        if self.world > 1:
            import torch.distributed as dist
            dist.barrier()

    def close(self) -> None:
        """Leave the process group (data-parallel runs)."""
        if self.world > 1:
            import torch.distributed as dist
            if dist.is_initialized():
                dist.barrier()
                dist.destroy_process_group()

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
        return tqdm(total=self.max_steps, disable=not progress or not self.main, desc=desc, initial=step)

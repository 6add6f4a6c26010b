"""`map_jobs`: a function over independent jobs, in spawned worker processes or in this one, with a
progress bar (results in completion order)."""
from __future__ import annotations

from typing import Callable, Iterable


def map_jobs(fn: Callable[[dict], dict], jobs: Iterable[dict], workers: int = 1, desc: str = "jobs",
             progress: bool = True) -> list[dict]:
    """[fn(job) for job in jobs], over `workers` spawned processes when more than one (`fn` must be a
    module-level function that never raises)."""
    from tqdm import tqdm
    jobs = list(jobs)
    if workers > 1:
        import multiprocessing as mp
        with mp.get_context("spawn").Pool(workers) as pool:
            return list(tqdm(pool.imap_unordered(fn, jobs), total=len(jobs), desc=desc, disable=not progress))
    return [fn(job) for job in tqdm(jobs, desc=desc, disable=not progress)]

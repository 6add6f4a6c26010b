"""Running many independent jobs: one interface, two backends.

    config = PoolConfig(workers=2)                     # or PoolConfig(ray="auto"), from --workers / --ray
    for result in run_jobs(fn, jobs, config, desc="episodes"):   # completion order, a progress bar
        ...

A job is a dict and `fn(job) -> dict` a module-level function that never raises (an error is a
result) and depends on nothing but its job: a job is a pure function of what it names (task,
seed, config), so it gives the same result on either backend.

- **local** (default): spawned worker processes (`workers`; 1 runs the jobs in this process), a
  fresh process after `max_tasks_per_child` jobs where a caller asks for one.
- **Ray** (`ray="auto"` or a cluster's address, `--ray`): each job a Ray task needing
  `cpus_per_job` CPUs; a job whose worker or node dies runs again, the same job, up to `retries`
  times. Ray is the optional extra `tampil[scale]` (`./tampil setup --scale`); without it
  `PoolError` says how to install it.

Both pin each job's threads the same way (`threads`: OMP/MKL/OpenBLAS and torch intra-op threads)
before it runs, so that a job's floating point does not depend on the backend. Results are
written by the callers (atomically, one file a job, or a manifest rebuilt from them), so a
resumed run skips what is done and a retried job leaves nothing doubled.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Callable, Iterable, Iterator

THREAD_VARIABLES = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")
INSTALL = "./tampil setup --scale (or pip install 'tampil[scale]')"


class PoolError(RuntimeError):
    """A backend that cannot run (Ray missing, a cluster not found); the message says what to do."""


@dataclass(frozen=True)
class PoolConfig:
    workers: int = 1                          # local processes (1: in this process)
    ray: str | None = None                    # None: local; "auto" or a cluster address: Ray
    cpus_per_job: float = 1.0                 # Ray: the CPUs each job is scheduled with
    threads: int = 1                          # threads each job runs with, in either backend
    max_tasks_per_child: int | None = None    # local: a fresh process after this many jobs
    retries: int = 3                          # Ray: reruns of a job whose worker died

    def __post_init__(self):
        if self.workers < 1 or self.threads < 1 or self.cpus_per_job <= 0 or self.retries < 0:
            raise ValueError(f"PoolConfig: workers, threads >= 1, cpus_per_job > 0, retries >= 0; got {self}")

    @property
    def backend(self) -> str:
        return "local" if self.ray is None else "ray"


def pin_threads(threads: int) -> None:
    """This process's numeric threads: the environment of libraries still to load, and torch's."""
    for name in THREAD_VARIABLES:
        os.environ[name] = str(threads)
    try:
        import torch
    except ImportError:     # pragma: no cover - torch is a dependency
        return
    if torch.get_num_threads() != threads:
        torch.set_num_threads(threads)


def _pinned(fn: Callable, threads: int, job):
    pin_threads(threads)
    return fn(job)


def _init_local(threads: int) -> None:
    pin_threads(threads)


def run_jobs(fn: Callable, jobs: Iterable, config: PoolConfig = PoolConfig(), desc: str = "jobs",
             progress: bool = True, done: int = 0, status: Callable | None = None) -> Iterator:
    """fn(job) for every job, yielded in completion order, with a progress bar (`done`: jobs
    finished before, counted in it; `status(result)`: the bar's postfix after each result)."""
    from tqdm import tqdm
    jobs = list(jobs)
    bar = tqdm(total=len(jobs) + done, initial=done, desc=desc, disable=not progress, unit="job")
    try:
        results = _ray(fn, jobs, config) if config.ray is not None else _local(fn, jobs, config)
        for r in results:
            bar.update(1)
            if status is not None:
                bar.set_postfix(status(r))
            yield r
    finally:
        bar.close()


def map_jobs(fn: Callable, jobs: Iterable, workers: int = 1, desc: str = "jobs",
             progress: bool = True, config: PoolConfig | None = None) -> list:
    """[fn(job) for job in jobs] in completion order (`config`, else a local pool of `workers`)."""
    return list(run_jobs(fn, jobs, config or PoolConfig(workers=workers), desc, progress))


def _local(fn, jobs: list, config: PoolConfig) -> Iterator:
    if config.workers > 1 and len(jobs) > 1:
        import functools
        import multiprocessing as mp
        saved = {name: os.environ.get(name) for name in THREAD_VARIABLES}
        os.environ.update({name: str(config.threads) for name in THREAD_VARIABLES})   # what workers inherit
        try:
            pool = mp.get_context("spawn").Pool(config.workers, initializer=_init_local, initargs=(config.threads,),
                                                maxtasksperchild=config.max_tasks_per_child)
            try:
                yield from pool.imap_unordered(functools.partial(_pinned, fn, config.threads), jobs)
            finally:
                pool.terminate()
                pool.join()
        finally:
            for name, value in saved.items():
                if value is None:
                    os.environ.pop(name, None)
                else:
                    os.environ[name] = value
        return
    for job in jobs:
        yield _pinned(fn, config.threads, job)


def ray_module():
    """The `ray` module; PoolError saying how to install it when it is missing."""
    try:
        import ray
    except ImportError:
        raise PoolError(f"--ray needs Ray, the optional extra tampil[scale]: {INSTALL}") from None
    return ray


def _ray(fn, jobs: list, config: PoolConfig) -> Iterator:
    ray = ray_module()
    if not ray.is_initialized():
        env = {name: str(config.threads) for name in THREAD_VARIABLES}
        try:
            ray.init(address=config.ray, runtime_env={"env_vars": env}, log_to_driver=False,
                     logging_level="WARNING", configure_logging=True)
        except ConnectionError as err:
            raise PoolError(f"--ray {config.ray}: no Ray cluster there ({err}); start one with ray start --head") from None
    task = ray.remote(num_cpus=config.cpus_per_job, max_retries=config.retries)(_pinned)
    pending = [task.remote(fn, config.threads, job) for job in jobs]
    while pending:
        done, pending = ray.wait(pending, num_returns=1)
        for ref in done:
            yield ray.get(ref)


def add_pool_flags(parser, workers: int = 2) -> None:
    """--workers and --ray on an argparse parser (`pool_config` reads them)."""
    parser.add_argument("--workers", type=int, default=workers, help=f"local worker processes (default {workers})")
    parser.add_argument("--ray", metavar="auto|ADDRESS",
                        help="run the jobs as tasks on a Ray cluster instead (auto: the one this machine joined; "
                             f"needs the scale extra: {INSTALL})")


def pool_config(args, **fixed) -> PoolConfig:
    """The `PoolConfig` of parsed --workers / --ray flags (ValueError on bad values)."""
    return PoolConfig(workers=args.workers, ray=args.ray, **fixed)

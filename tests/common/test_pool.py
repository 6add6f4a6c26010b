"""common.pool: one interface, two backends (local processes, a Ray cluster on loopback), the same
results, threads pinned alike, a killed worker's job run again."""
import os
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from common.pool import PoolConfig, PoolError, map_jobs, run_jobs


def square(job: dict) -> dict:
    """A pure job: its result depends on the job alone, and says how many threads it ran with."""
    import torch
    return {"i": job["i"], "square": job["i"] ** 2, "torch_threads": torch.get_num_threads(),
            "omp": os.environ.get("OMP_NUM_THREADS")}


def dies_once(job: dict) -> dict:
    """Kills its own worker process the first time it runs (a marker file remembers), then succeeds."""
    marker = Path(job["marker"])
    if job["i"] == 1 and not marker.exists():
        marker.write_text("died")
        os._exit(1)
    return {"i": job["i"], "pid": os.getpid()}


JOBS = [{"i": k} for k in range(6)]


def test_local_backends_give_the_same_results_with_pinned_threads(capsys):
    here = map_jobs(square, JOBS, workers=1, progress=False)
    there = list(run_jobs(square, JOBS, PoolConfig(workers=2, threads=1), "squares"))
    assert sorted(there, key=lambda r: r["i"]) == here
    assert all(r["torch_threads"] == 1 and r["omp"] == "1" for r in here + there)
    err = capsys.readouterr().err
    assert "squares" in err and "6/6" in err                      # the bar counted the jobs as they came
    assert map_jobs(dict, [], workers=2, progress=False) == []
    two = map_jobs(square, JOBS[:2], config=PoolConfig(workers=2, threads=2), progress=False)
    assert {r["torch_threads"] for r in two} == {2}


def test_bad_configs_and_a_missing_cluster_are_clear_errors():
    with pytest.raises(ValueError, match="workers"):
        PoolConfig(workers=0)
    ray = pytest.importorskip("ray", reason="the scale extra (ray) is not installed")
    if ray.is_initialized():
        ray.shutdown()
    with pytest.raises(PoolError, match="ray start --head"):
        list(run_jobs(square, JOBS[:1], PoolConfig(ray=f"127.0.0.1:{free_port()}"), progress=False))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """A Ray head on loopback with 2 CPUs, started and stopped here (bounded in time)."""
    ray = pytest.importorskip("ray", reason="the scale extra (ray) is not installed")
    exe = shutil.which("ray", path=str(Path(sys.executable).parent))
    if exe is None:
        pytest.skip("no ray executable beside this interpreter")
    import secrets
    port = free_port()
    temp = tmp_path_factory.mktemp("ray")
    saved = os.environ.get("RAY_AUTH_TOKEN")
    os.environ["RAY_AUTH_TOKEN"] = secrets.token_hex(32)     # the cluster's token, shared with this driver
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0"}
    subprocess.run([exe, "start", "--head", "--node-ip-address", "127.0.0.1", "--port", str(port), "--num-cpus", "2",
                    "--include-dashboard", "false", "--temp-dir", str(temp), "--disable-usage-stats"],
                   check=True, capture_output=True, timeout=120, env=env)
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])     # these test jobs travel by value
    try:
        yield f"127.0.0.1:{port}"
    finally:
        if ray.is_initialized():
            ray.shutdown()
        subprocess.run([exe, "stop", "--force"], capture_output=True, timeout=120, env=env)
        if saved is None:
            os.environ.pop("RAY_AUTH_TOKEN", None)
        else:
            os.environ["RAY_AUTH_TOKEN"] = saved


def test_ray_gives_the_local_results_with_the_same_threads(cluster):
    local = map_jobs(square, JOBS, workers=2, progress=False)
    remote = list(run_jobs(square, JOBS, PoolConfig(ray=cluster, threads=1), progress=False))
    key = lambda r: r["i"]                                              # noqa: E731
    assert sorted(remote, key=key) == sorted(local, key=key)


def test_a_killed_ray_worker_costs_only_its_job_which_runs_again(cluster, tmp_path):
    jobs = [{"i": k, "marker": str(tmp_path / "died")} for k in range(4)]
    results = list(run_jobs(dies_once, jobs, PoolConfig(ray=cluster), progress=False))
    assert (tmp_path / "died").exists()                                # job 1's first worker did die
    assert sorted(r["i"] for r in results) == [0, 1, 2, 3]              # nothing lost, nothing doubled


def test_a_resumed_ray_run_skips_its_finished_episodes(cluster, tmp_path, capsys):
    from sim.generate import main as generate
    args = ["--tasks", "pick_and_lift", "--episodes", "1", "--samples", "0", "--size", "32", "--no-progress",
            "--ray", cluster, "--out", str(tmp_path / "d")]
    assert generate(args) == 0
    episode = next((tmp_path / "d").rglob("*.h5"))
    first = (episode.stat().st_mtime_ns, episode.read_bytes())
    assert generate(args) == 0                                          # resumed: nothing left to run
    assert (episode.stat().st_mtime_ns, episode.read_bytes()) == first
    assert "train/pick_and_lift: 1 saved" in capsys.readouterr().out

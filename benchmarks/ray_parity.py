"""The Ray backend against the local pool, on a loopback cluster started here: the same files, the same
results, a killed worker's episode run again.

    python benchmarks/ray_parity.py [--episodes 2] [--tasks all] [--bench-tasks stack_blocks,pick_and_lift,push_buttons]
        [--bench-episodes 4] [--cpus 2] [--out runs/ray-parity] [--page docs/ray_parity.md]

1. `sim.generate` of `--episodes` training episodes of every task, once with `--workers CPUS` and once with
   `--ray` on a head started here (127.0.0.1 only, `--cpus` CPUs): every episode file compared by SHA-256.
2. `integration.benchmark` (oracle + expert) of `--bench-tasks` x `--bench-episodes`, both ways: every
   episode's result compared with the timing fields left out (seconds, wall_seconds, overhead).
3. The same generation on Ray again into a fresh directory, with one Ray worker process killed (SIGKILL) while
   it runs an episode: the run completes, and every file is there once and equals the local pool's.
Wall times of each side are in the page, measured in this one run. Exits 1 when anything differs.
"""
from __future__ import annotations

import hashlib
import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from common.cli import command_parser  # noqa: E402
from common.report import command_line, publish  # noqa: E402

TIMING = ("seconds", "wall_seconds", "overhead", "sim_seconds")


def run(cmd: list[str], env: dict) -> float:
    t = time.perf_counter()
    subprocess.run(cmd, check=True, env=env, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t


def digests(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(root.rglob("*.h5"))}


def results(root: Path) -> dict[str, dict]:
    out = {}
    for p in sorted((root / "episodes").glob("*/*/*.json")):
        r = json.loads(p.read_text())
        r.pop("traceback", None)
        out[str(p.relative_to(root))] = {k: v for k, v in r.items() if k not in TIMING}
    return out


def kill_one_worker(delay: float, log: list) -> None:
    """After `delay` s, SIGKILL one Ray worker process that is running a job."""
    time.sleep(delay)
    out = subprocess.run(["pgrep", "-f", "ray::_pinned"], capture_output=True, text=True).stdout.split()
    if out:
        os.kill(int(out[0]), signal.SIGKILL)
        log.append(int(out[0]))


def main(argv: list[str] | None = None) -> int:
    ap = command_parser(__doc__, prog="python benchmarks/ray_parity.py")
    ap.add_argument("--episodes", type=int, default=2)
    ap.add_argument("--tasks", default="all")
    ap.add_argument("--bench-tasks", default="stack_blocks,pick_and_lift,push_buttons")
    ap.add_argument("--bench-episodes", type=int, default=4)
    ap.add_argument("--cpus", type=int, default=2)
    ap.add_argument("--kill-after", type=float, default=20.0, help="seconds into the killed run")
    ap.add_argument("--out", default="runs/ray-parity")
    ap.add_argument("--page", default="docs/ray_parity.md")
    args = ap.parse_args(argv)
    out = Path(args.out)
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    py = sys.executable
    ray = str(Path(py).parent / "ray")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = {**os.environ, "RAY_AUTH_TOKEN": secrets.token_hex(32), "RAY_USAGE_STATS_ENABLED": "0"}
    address = f"127.0.0.1:{port}"
    gen = [py, "-m", "sim.generate", "--tasks", args.tasks, "--episodes", str(args.episodes), "--no-progress"]
    bench = [py, "-m", "integration.benchmark", "--tasks", args.bench_tasks, "--episodes", str(args.bench_episodes)]
    wall = {}
    subprocess.run([ray, "start", "--head", "--node-ip-address", "127.0.0.1", "--port", str(port), "--num-cpus",
                    str(args.cpus), "--include-dashboard", "false", "--disable-usage-stats",
                    "--temp-dir", str(out.resolve() / "ray")], check=True, env=env, capture_output=True)
    killed: list[int] = []
    try:
        wall["generate, local"] = run(gen + ["--out", str(out / "gen-local"), "--workers", str(args.cpus)], env)
        wall["generate, Ray"] = run(gen + ["--out", str(out / "gen-ray"), "--ray", address], env)
        wall["benchmark, local"] = run(bench + ["--out", str(out / "bench-local"), "--workers", str(args.cpus)], env)
        wall["benchmark, Ray"] = run(bench + ["--out", str(out / "bench-ray"), "--ray", address], env)
        killer = threading.Thread(target=kill_one_worker, args=(args.kill_after, killed))
        killer.start()
        wall["generate, Ray, a worker killed"] = run(gen + ["--out", str(out / "gen-killed"), "--ray", address], env)
        killer.join()
    finally:
        subprocess.run([ray, "stop", "--force"], env=env, capture_output=True)
    local, remote, after_kill = (digests(out / d) for d in ("gen-local", "gen-ray", "gen-killed"))
    bl, br = results(out / "bench-local"), results(out / "bench-ray")
    same_files = local == remote and len(local) > 0
    same_results = bl == br and len(bl) > 0
    survived = after_kill == local and bool(killed)
    rows = [
        ("episode files, local vs Ray", f"{len(local)} files", "byte-identical" if same_files else
         f"{sum(local.get(k) != v for k, v in remote.items())} differ"),
        ("benchmark results, local vs Ray (timing aside)", f"{len(bl)} episodes", "equal" if same_results else "differ"),
        ("a Ray worker killed mid-run", f"pid {killed[0] if killed else '-'}",
         "completed, every file once, equal to the local pool's" if survived else "lost or differs"),
    ]
    lines = ["# The Ray backend against the local pool", "",
             f"Regenerate: `{command_line(__file__, argv)}`", "",
             f"A Ray head on 127.0.0.1 with {args.cpus} CPUs, started and stopped by the script; the local pool had "
             f"{args.cpus} workers. Generation: {args.episodes} training episodes of every task; benchmark: "
             f"{args.bench_tasks} x {args.bench_episodes} (oracle + expert).", "",
             "| check | size | result |", "|---|---|---|"] + [f"| {a} | {b} | {c} |" for a, b, c in rows]
    lines += ["", "| run | wall s |", "|---|---|"] + [f"| {k} | {v:.1f} |" for k, v in wall.items()]
    publish("\n".join(lines) + "\n", args.page)
    return 0 if same_files and same_results and survived else 1


if __name__ == "__main__":
    sys.exit(main())

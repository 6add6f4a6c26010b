"""python -m integration.benchmark: success of chained plans, per task and mode.

    python -m integration.benchmark --tasks all --episodes 20 --grounding oracle --policy expert --out out/bench
    python -m integration.benchmark --tasks all --episodes 20 --replans 0 --out out/bench        # no replanning
    python -m integration.benchmark --tasks all --episodes 20 --disturb after=1 --out out/bench  # disturbed
    python -m integration.benchmark --tasks random:200 --episodes 1 --range test --out out/bench-random

Every run of one mode (grounding + policy + replanning budget + disturbance) writes one JSON file
an episode under OUT/episodes/<mode>/<task>/<seed>.json (atomically), so a rerun skips finished
episodes and runs of other modes into the same OUT add columns to the same report. After each
run, OUT/results.json, OUT/results.md and OUT/*.png are rebuilt from every episode file present:
per task and mode the success rate with its 95% Wilson interval, success after k actions (the
share of episodes that completed at least k plan steps, as CALVIN reports chains), replans used,
false successes, wall seconds an episode and the loop's overhead (grounding + planning +
monitoring over execution time). OUT/index.html is the run's page (`integration.report`, `--no-page`
to skip): the tables, charts and a detail per episode; for it, each failed episode and the first
success of each task reruns with a Meshcat recording (`--no-record-failures` to skip), writing its
log and storyboard too where `--logs` kept none. OUT/episodes/<mode>/runs.jsonl keeps each run's
command, code version, machine and checkpoints (with sha256).

Seeds: `--range fit|validation|test` (default validation; `common.seeds.CHAIN_RANGES`: 8,000,000,
9,000,000 and 2,000,000 + episode) picks the range; episode i of every task and mode has seed
base + i (paired across modes), disjoint from the dataset's (`sim.generate` derives 63-bit seeds
by SHA-256; checked at start for the default dataset). Fit is for anything fitted to episodes,
validation for every choice, test for the figures reported, once per shipped change. `--tasks
random:N` adds the random compositions of seeds base + 0 .. base + N - 1
(`sim.tasks.random_composition`, named random-v<version>-<seed>; usually with `--episodes 1`). An
OUT holds one range: a run is refused (exit 2) when its episode or composition seeds leave the
range asked or OUT already holds episodes of another. Each episode file and each summary of
results.json name the range (and a random composition's generator version); results pool a
version's random compositions as the row random-v<version>.
"""
from __future__ import annotations

from common.cli import command_parser

import argparse
import json
import sys
import time
import traceback
from pathlib import Path

from common.pool import PoolError, add_pool_flags, pool_config, run_jobs
from common.stats import wilson

from common.seeds import CHAIN_RANGES, DEFAULT_SPLIT, RANGE_SIZE, SPLITS, SeedRangeError, one_range

REPORT_FILES = ("results.md", "results.json", "success.png", "success_after_k.png")


def mode_name(grounding: str, policy: str, replans: int, disturb: int | None, belief: bool = False,
              inspect: bool = False, see_goal: bool = True) -> str:
    return (f"{grounding}+{policy}" + ("+belief" * belief) + ("+inspect" * inspect)
            + ("+stop-on-belief" * (belief and not see_goal)) + f"_replans{replans}"
            + (f"_disturb{disturb}" if disturb else ""))


def select_tasks(text: str, base: int = CHAIN_RANGES[DEFAULT_SPLIT]) -> list[str]:
    """Task names from a comma-separated list of names and the groups all, tasks, compositions and
    random:N (the random compositions of seeds base + 0 .. base + N - 1)."""
    from sim.tasks import composition_names, get_task, task_names
    from sim.tasks.random_compositions import task_name
    groups = {"all": task_names() + composition_names(), "tasks": task_names(), "compositions": composition_names()}
    names = []
    for t in (t.strip() for t in text.split(",")):
        if t.startswith("random:"):
            try:
                n = int(t.split(":", 1)[1])
            except ValueError:
                raise ValueError(f"--tasks {t}: random:N takes a number of compositions") from None
            if not 0 < n <= RANGE_SIZE:
                raise ValueError(f"--tasks {t}: N must be 1..{RANGE_SIZE:,}")
            names += [m for m in (task_name(base + i) for i in range(n)) if m not in names]
            continue
        for n in groups.get(t, [t] if t else []):
            get_task(n)   # KeyError names the unknown one
            if n not in names:
                names.append(n)
    return names


def composition_seed(task: str) -> int | None:
    """A random composition's seed (None: `task` is not one)."""
    from sim.tasks.random_compositions import parse_name
    parsed = parse_name(task)
    return None if parsed is None else parsed[1]


def generator_version(task: str) -> int | None:
    """A random composition's generator version (None: `task` is not one)."""
    from sim.tasks.random_compositions import parse_name
    parsed = parse_name(task)
    return None if parsed is None else parsed[0]


def episode_range(episode: dict) -> str | None:
    """The range an episode file ran in: as recorded, else its seeds' (None: outside every range)."""
    if episode.get("range"):
        return episode["range"]
    seeds = [episode["seed"]] + [s for s in [composition_seed(episode.get("task", ""))] if s is not None]
    try:
        return one_range(seeds, CHAIN_RANGES)
    except SeedRangeError:
        return None


def check_range(split: str, tasks: list[str], seeds: list[int], out: Path) -> None:
    """SeedRangeError unless every episode seed and composition seed lies in `split`'s range and
    OUT holds no episode of another range."""
    one_range(seeds + [s for s in map(composition_seed, tasks) if s is not None], CHAIN_RANGES,
              "the episode and composition seeds")   # the episode seeds are the split's, so any other mixes
    found = {episode_range(e) or "unnamed" for tasks_ in load_episodes(out).values() for eps in tasks_.values()
             for e in eps}
    other = sorted(found - {split})
    if other:
        raise SeedRangeError(f"--out {out} holds episodes of the {' and '.join(other)} range{'s' * (len(other) > 1)}; "
                             f"a {split} run needs another --out")


SPEC_KEYS = ("grounding", "policy", "replans", "disturb", "belief", "inspect", "see_goal")
"""What a mode runs with, beside (task, seed): each episode file keeps them as its "spec", so that
the episode can run again (`integration.report` reruns failures with a recording)."""


def episode_config(job: dict):
    """(EpisodeSpec, LoopConfig) of a job: its task and seed and the SPEC_KEYS."""
    from integration.episode import EpisodeSpec
    from integration.loop import LoopConfig
    spec = EpisodeSpec(task=job["task"], seed=job["seed"], grounding=job["grounding"], policy=job["policy"],
                       belief=job.get("belief"), inspect=job.get("inspect"))
    config = LoopConfig(replans=job["replans"], disturb_after=job["disturb"], seed=job["seed"],
                        record_truth=job.get("record_truth", False), see_goal=job.get("see_goal", True))
    return spec, config


def _run_job(job: dict) -> dict:
    """One episode in a worker process; never raises (an error is a failed episode)."""
    from integration.episode import quiet_drake, run_episode
    quiet_drake()
    t = time.perf_counter()
    try:
        spec, config = episode_config(job)
        result = run_episode(spec, config, out=job.get("logs")).to_dict()
    except Exception as err:  # counted as a failure with its traceback, the run goes on
        result = {"task": job["task"], "seed": job["seed"], "success": False, "false_success": False,
                  "cause": "error", "reason": f"{type(err).__name__}: {err}", "steps_done": 0, "actions": 0,
                  "replans": 0, "wall_seconds": time.perf_counter() - t, "overhead": None,
                  "traceback": traceback.format_exc()[-2000:]}
    result["mode"] = job["mode"]
    result["range"] = job["range"]
    result["spec"] = {k: job.get(k) for k in SPEC_KEYS}
    if generator_version(job["task"]) is not None:
        result["generator_version"] = generator_version(job["task"])
    from common.files import atomic_write_text
    atomic_write_text(Path(job["path"]), json.dumps(result, default=float))
    return result


def load_episodes(out: Path) -> dict[str, dict[str, list[dict]]]:
    """mode -> task -> episode results, from every file under OUT/episodes."""
    found: dict[str, dict[str, list[dict]]] = {}
    for path in sorted((out / "episodes").glob("*/*/*.json")):
        try:
            r = json.loads(path.read_text())
        except json.JSONDecodeError:
            continue
        found.setdefault(path.parts[-3], {}).setdefault(path.parts[-2], []).append(r)
    return found


def summarise(episodes: list[dict]) -> dict:
    n = len(episodes)
    k = sum(bool(e["success"]) for e in episodes)
    lo, hi = wilson(k, n)
    longest = max((e.get("steps_done", 0) for e in episodes), default=0)
    after = [sum(e.get("steps_done", 0) >= j for e in episodes) / n for j in range(1, longest + 1)] if n else []
    secs = [e.get("seconds") for e in episodes if e.get("seconds")]
    loop = sum(s["ground"] + s["plan"] + s["monitor"] for s in secs)
    execute = sum(s["execute"] for s in secs)
    causes: dict[str, int] = {}
    for e in episodes:
        if not e["success"]:
            causes[e.get("cause") or "unknown"] = causes.get(e.get("cause") or "unknown", 0) + 1
    first = sum(bool(e["success"]) and e.get("replans", 0) == 0 for e in episodes)
    return {"episodes": n, "successes": k, "rate": k / n if n else 0.0, "wilson95": [lo, hi],
            "first_try": first, "first_try_rate": first / n if n else 0.0,
            "first_try_wilson95": list(wilson(first, n)),
            "success_after_k": after, "replans_mean": sum(e.get("replans", 0) for e in episodes) / max(n, 1),
            "replans_max": max((e.get("replans", 0) for e in episodes), default=0),
            "false_successes": sum(bool(e.get("false_success")) for e in episodes),
            "wall_seconds_mean": sum(e.get("wall_seconds", 0.0) for e in episodes) / max(n, 1),
            "overhead": loop / execute if execute else None, "failures": causes,
            "seeds_failed": sorted(e["seed"] for e in episodes if not e["success"]),
            "range": "/".join(sorted({episode_range(e) or "none" for e in episodes}))}


def pooled(tasks: dict[str, list[dict]]) -> dict[str, dict]:
    """The summary of each generator version's random compositions together, as row random-v<version>
    (with how many compositions and the ones that failed)."""
    rows: dict[int, list[str]] = {}
    for task in tasks:
        if generator_version(task) is not None:
            rows.setdefault(generator_version(task), []).append(task)
    out = {}
    for version, names in sorted(rows.items()):
        s = summarise([e for n in names for e in tasks[n]])
        s.update(generator_version=version, compositions=len(names),
                 tasks_failed=sorted(n for n in names if not all(e["success"] for e in tasks[n])))
        out[f"random-v{version}"] = s
    return out


def report(out: Path) -> dict:
    """Rebuild results.json, results.md and the plots from the episode files."""
    from common.files import atomic_write_text
    from sim.tasks import composition_names, task_names
    data = load_episodes(out)
    order = [t for t in task_names() + composition_names()]
    results = {}
    for mode, tasks in sorted(data.items()):
        results[mode] = {task: summarise(eps) for task, eps in sorted(tasks.items(), key=lambda kv: _rank(kv[0], order))}
        for task, s in results[mode].items():
            if generator_version(task) is not None:
                s["generator_version"] = generator_version(task)
        results[mode].update(pooled(tasks))
    atomic_write_text(out / "results.json", json.dumps(results, indent=1))
    commands = {p.parent.name: p.read_text().strip() for p in (out / "episodes").glob("*/command.txt")}
    atomic_write_text(out / "results.md", markdown(results, order, commands))
    if results:
        plot(results, order, out)
    return results


def shown_tasks(results: dict, order: list[str]) -> list[str]:
    """The rows of the report's tables and plots: every task but single random compositions (pooled)."""
    return sorted({t for m in results for t in results[m] if generator_version(t) is None}, key=lambda t: _rank(t, order))


def _rank(task: str, order: list[str]) -> tuple:
    return (order.index(task) if task in order else len(order), task)


def markdown(results: dict, order: list[str], commands: dict[str, str] | None = None) -> str:
    lines = ["# Chained-plan benchmark", "",
             "`python -m integration.benchmark` (see its --help); success = the goal holds per the grounding "
             "and per the simulator's symbolic state. Interval: 95% Wilson. after k: share of episodes that "
             "completed at least k plan steps. overhead: (grounding + planning + monitoring) / execution wall time. "
             "first try: succeeded without a replan; episodes are deterministic in (task, seed, modes), so an "
             "episode with a budget runs exactly as it would with `--replans 0` up to its first replan, and "
             "first try is the success of `--replans 0` on the same seeds (tests/integration checks the "
             "equivalence; run `--replans 0` to measure it directly).", ""]
    modes = list(results)
    tasks = shown_tasks(results, order)
    ranges = sorted({s["range"] for m in modes for s in results[m].values() if s.get("range")})
    if ranges:
        lines += [f"Seeds: the {' and '.join(ranges)} range (`common.seeds.CHAIN_RANGES`)"
                  + "; each random composition is pooled in its random-v<version> row (one per composition in "
                    "results.json)." * any(t.startswith("random-v") for t in tasks), ""]
    if commands:
        lines += ["Made by (each mode's runs, in order; a rerun skips finished episodes):", "", "```"]
        lines += [commands[m] for m in modes if m in commands] + ["```", ""]
    lines += ["## Success rate per task and mode", "",
              "| task | " + " | ".join(modes) + " |", "|---|" + "---|" * len(modes)]
    for t in tasks:
        cells = []
        for m in modes:
            s = results[m].get(t)
            cells.append("-" if s is None else
                         f"{s['successes']}/{s['episodes']} ({s['rate']:.0%}, {s['wilson95'][0]:.0%}-{s['wilson95'][1]:.0%})")
        lines.append(f"| {t} | " + " | ".join(cells) + " |")
    for m in modes:
        lines += ["", f"## {m}", "",
                  "| task | success | 95% interval | first try (no replan) | success after k = 1, 2, ... "
                  "| replans mean / max | false successes | wall s / episode | overhead | failures (cause: count) |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for t in tasks:
            s = results[m].get(t)
            if s is None:
                continue
            after = " ".join(f"{x:.2f}" for x in s["success_after_k"]) or "-"
            ov = "-" if s["overhead"] is None else f"{s['overhead']:.2%}"
            fails = ", ".join(f"{k}: {v}" for k, v in sorted(s["failures"].items())) or "-"
            lines.append(f"| {t} | {s['successes']}/{s['episodes']} | {s['wilson95'][0]:.2f}-{s['wilson95'][1]:.2f} | "
                         f"{s['first_try']}/{s['episodes']} | {after} | {s['replans_mean']:.2f} / {s['replans_max']} | {s['false_successes']} | "
                         f"{s['wall_seconds_mean']:.1f} | {ov} | {fails} |")
        for t in tasks:
            failed = results[m].get(t, {}).get("tasks_failed")
            if failed:
                lines += ["", f"{t} ({results[m][t]['compositions']} compositions) failed: {', '.join(failed)}"]
    return "\n".join(lines) + "\n"


def plot(results: dict, order: list[str], out: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from common.figures import save_figure
    modes = list(results)
    tasks = shown_tasks(results, order)
    fig, ax = plt.subplots(figsize=(max(8, 0.55 * len(tasks) * max(1, len(modes)) ** 0.5 + 3), 4.5))
    width = 0.8 / len(modes)
    for i, m in enumerate(modes):
        xs, ys, err = [], [], [[], []]
        for j, t in enumerate(tasks):
            s = results[m].get(t)
            if s is None:
                continue
            xs.append(j + (i - (len(modes) - 1) / 2) * width)
            ys.append(s["rate"])
            err[0].append(s["rate"] - s["wilson95"][0])
            err[1].append(s["wilson95"][1] - s["rate"])
        ax.bar(xs, ys, width, yerr=err, capsize=2, label=m)
    ax.set_xticks(range(len(tasks)))
    ax.set_xticklabels(tasks, rotation=60, ha="right", fontsize=7)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("success rate (95% Wilson interval)")
    ax.axhline(0.95, color="gray", lw=0.6, ls="--")
    ax.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    save_figure(fig, out / "success.png")

    fig, axes = plt.subplots(1, len(modes), figsize=(4.5 * len(modes), 3.6), squeeze=False)
    for ax, m in zip(axes[0], modes):
        for t in tasks:
            s = results[m].get(t)
            if s is None or len(s["success_after_k"]) < 3:
                continue
            k = np.arange(1, len(s["success_after_k"]) + 1)
            ax.plot(k, s["success_after_k"], marker=".", label=t)
        ax.set_title(m, fontsize=8)
        ax.set_xlabel("k (plan steps completed)")
        ax.set_ylabel("share of episodes")
        ax.set_ylim(0, 1.05)
        if ax.get_lines():
            ax.legend(fontsize=6)
    fig.tight_layout()
    save_figure(fig, out / "success_after_k.png")


def main(argv: list[str] | None = None) -> int:
    from integration.loop import LoopConfig
    ap = command_parser(__doc__, prog="python -m integration.benchmark", epilog=1)
    ap.add_argument("--tasks", default="all", help="all | tasks | compositions | random:N | comma-separated names")
    ap.add_argument("--episodes", type=int, default=20, help="episodes per task (default 20)")
    ap.add_argument("--range", choices=SPLITS, default=DEFAULT_SPLIT,
                    help=f"the seed range (default {DEFAULT_SPLIT}; test: the reported figures, once per shipped change)")
    ap.add_argument("--grounding", default="oracle")
    ap.add_argument("--policy", default="expert")
    ap.add_argument("--replans", type=int, default=LoopConfig.replans, help=f"replanning budget (default {LoopConfig.replans})")
    ap.add_argument("--disturb", metavar="after=K")
    add_pool_flags(ap, workers=2)
    ap.add_argument("--out", required=True)
    ap.add_argument("--belief", metavar="FILE|none", help="fuse readings into a belief with this fitted model "
                    "(integration.belief; default with learned grounding: integration/belief.json; none: grounding "
                    "from scratch); the mode's name gets +belief")
    ap.add_argument("--inspect", action=argparse.BooleanOptionalAction, default=None,
                    help="inspect doubts that matter (integration.inspection; default: wherever there is a belief; "
                    "the mode's name gets +inspect)")
    ap.add_argument("--stop-on-belief", action="store_true", help="with a belief: stop once the belief's likeliest "
                    "state holds the goal, unseen by the latest reading (an ablation; the mode's name gets "
                    "+stop-on-belief)")
    ap.add_argument("--logs", action="store_true", help="also keep each episode's log.jsonl and storyboard.png")
    ap.add_argument("--record-truth", action="store_true",
                    help="fit range only: each grounding's true atoms in the logs (implies --logs), what "
                         "python -m integration.fit_belief fits from")
    ap.add_argument("--report-only", action="store_true", help="rebuild the report from the episode files")
    ap.add_argument("--no-page", dest="page", action="store_false",
                    help="no OUT/index.html (integration.report: the run's page; default: written after each run)")
    ap.add_argument("--no-record-failures", dest="record_failures", action="store_false",
                    help="for the page, no reruns of the failed episodes and each task's first success with a Meshcat "
                         "recording (default: recorded, OUT/recordings; integration.report)")
    ap.add_argument("--publish", metavar="DIR", help="also copy the report (results.md/.json, PNGs) into DIR, "
                    "e.g. docs/integration_benchmark")
    args = ap.parse_args(argv)
    from integration.episode import BadInput, EpisodeSpec, belief_file, check_modes, inspects, quiet_drake
    from integration.run_task import parse_disturb
    quiet_drake()
    out = Path(args.out)
    if args.report_only:
        results = report(out)
        print(f"wrote {out / 'results.md'}")
        if args.page:
            from integration.report import page
            print(f"wrote {page(out, results)}")
        publish(out, args.publish)
        return 0
    base = CHAIN_RANGES[args.range]
    seeds = [base + i for i in range(args.episodes)]
    try:
        if not 0 < args.episodes <= RANGE_SIZE:
            raise ValueError(f"--episodes must be 1..{RANGE_SIZE:,}, got {args.episodes}")
        tasks = select_tasks(args.tasks, base)
        disturb = parse_disturb(args.disturb)
        spec = EpisodeSpec(grounding=args.grounding, policy=args.policy, belief=args.belief, inspect=args.inspect)
        check_modes(spec)
        if args.record_truth and args.range != "fit":
            raise ValueError(f"--record-truth: only with --range fit (truth feeds fitting, never a {args.range} run)")
        check_range(args.range, tasks, seeds, out)
        pool = pool_config(args, max_tasks_per_child=10)   # a fresh process every 10 episodes (Drake's memory)
    except (KeyError, ValueError, BadInput) as err:
        print(f"error: {err.args[0] if err.args else err}", file=sys.stderr)
        return 2
    from sim.generate import dataset_seeds
    clash = set(seeds) & dataset_seeds()
    if clash:
        print(f"error: benchmark seeds {sorted(clash)[:5]} are dataset seeds", file=sys.stderr)
        return 2
    mode = mode_name(args.grounding, args.policy, args.replans, disturb, belief_file(spec) is not None, inspects(spec),
                     not args.stop_on_belief)
    logs = args.logs or args.record_truth
    from common.files import atomic_write_text
    command = "python -m integration.benchmark " + " ".join(
        a for a in (argv if argv is not None else sys.argv[1:]) if a != "--report-only")
    path = out / "episodes" / mode / "command.txt"    # every distinct command that added to this mode
    seen = path.read_text().splitlines() if path.is_file() else []
    atomic_write_text(path, "\n".join(seen + [command] * (command not in seen)) + "\n")
    from common.page import add_run, run_record
    from integration.episode import used_files
    from integration.report import RUNS_FILE
    add_run(path.parent / RUNS_FILE, run_record(command, used_files(spec)))
    jobs = []
    for task in tasks:
        for seed in seeds:
            path = out / "episodes" / mode / task / f"{seed}.json"
            if path.is_file():
                continue
            jobs.append({"task": task, "seed": seed, "grounding": args.grounding, "policy": args.policy,
                         "replans": args.replans, "disturb": disturb, "mode": mode, "path": str(path), "range": args.range,
                         "logs": str(out / "logs" / mode / task / str(seed)) if logs else None,
                         "belief": args.belief, "inspect": args.inspect, "see_goal": not args.stop_on_belief,
                         "record_truth": args.record_truth})
    done = len(tasks) * len(seeds) - len(jobs)
    where = f"Ray at {args.ray}" if args.ray else f"{args.workers} workers"
    print(f"{mode}: {len(jobs)} episodes to run ({done} already done), {where}", flush=True)
    from tqdm import tqdm
    try:
        for r in run_jobs(_run_job, jobs, pool, mode, done=done):
            if not r["success"]:
                tqdm.write(f"  {r['task']} seed {r['seed']}: {r.get('cause')}: {r.get('reason', '')[:160]}")
    except PoolError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    results = report(out)
    for task, s in results.get(mode, {}).items():
        if generator_version(task) is not None:   # pooled in its random-v<version> row
            continue
        print(f"{task:28s} {s['successes']:3d}/{s['episodes']:<3d} {s['rate']:6.1%}  "
              f"[{s['wilson95'][0]:.2f}, {s['wilson95'][1]:.2f}]  replans {s['replans_mean']:.2f}  "
              f"false successes {s['false_successes']}")
    print(f"wrote {out / 'results.md'}, {out / 'results.json'}, {out / 'success.png'}")
    if args.page:
        from integration.report import page, record_failures
        if args.record_failures:
            record_failures(out, pool)
        print(f"wrote {page(out, results)}")
    publish(out, args.publish)
    return 0


def publish(out: Path, dest: str | None) -> None:
    """Copy the report files of OUT into `dest` (each atomically)."""
    if dest is None:
        return
    import os
    import shutil
    import tempfile
    Path(dest).mkdir(parents=True, exist_ok=True)
    for name in REPORT_FILES:
        if (out / name).is_file():
            fd, tmp = tempfile.mkstemp(dir=dest, prefix=f".{name}.")
            os.close(fd)
            shutil.copyfile(out / name, tmp)
            os.chmod(tmp, 0o644)
            os.replace(tmp, Path(dest) / name)
    print(f"published the report in {dest}")


if __name__ == "__main__":
    sys.exit(main())

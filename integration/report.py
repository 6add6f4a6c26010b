"""python -m integration.report: the page of a benchmark run (OUT/index.html), or a comparison page.

    python -m integration.report out/bench                          # rebuild out/bench/index.html
    python -m integration.report out/bench --record-failures        # first record what is missing
    python -m integration.report out/oracle out/learned --out out/cmp   # which episodes changed outcome

`integration.benchmark ... --out OUT` writes the page itself after each run (`common.page`): the
commands, code versions, machines and checkpoints (sha256 from their cards) that made OUT, the
success table per task and mode (95% Wilson intervals), the success-after-k curves, the failure
causes, and a row per episode that sorts and filters. Opening a row shows its detail
(OUT/page/details/*.js, loaded on demand): the episode's numbers and reason, its crash's traceback,
its storyboard, its plans, each action's outcome with the monitor's verdict, replans and
disturbances, the belief's doubtful atoms after each reading and what each inspection changed (when
the log has them), and its Meshcat recording.

Recordings (`--record-failures`, on by default in the benchmark): episodes are deterministic in
(task, seed, modes), so each failed episode and the first success of each task and mode runs again
with a Meshcat recording, OUT/recordings/<mode>/<task>/<seed>.html, beside the rerun's result
(<seed>.json; a rerun whose outcome differs is reported). A rerun also writes the episode's
log.jsonl and storyboard.png into OUT/logs/<mode>/<task>/<seed>/ when the run kept none
(`--logs` keeps them for every episode); what is there already is skipped, so recording resumes.

Several DIRs: one row per (task, seed) that every run holds, a column per run and mode with its
outcome, and whether the outcome changed; written to --out (default: DIR1/compare), linking each
run's own page.
"""
from __future__ import annotations

import json
import os
import sys
from pathlib import Path
from urllib.parse import quote

from common.cli import command_parser
from common.page import Chart, Column, Page, Table, href, provenance, read_runs, write_page

RUNS_FILE = "runs.jsonl"     # OUT/episodes/<mode>/runs.jsonl: what made the mode's episodes (common.page.add_run)


def outcome(episode: dict) -> str:
    if episode.get("success"):
        return "success"
    return "error" if episode.get("cause") == "error" else "failure"


def log_dir(out: Path, mode: str, task: str, seed) -> Path:
    return out / "logs" / mode / task / str(seed)


def recording_path(out: Path, mode: str, task: str, seed) -> Path:
    return out / "recordings" / mode / task / f"{seed}.html"


# --- recordings ----------------------------------------------------------------------------------
def spec_of(episode: dict, mode: str) -> dict | None:
    """The SPEC_KEYS an episode ran with: its file's "spec", else read from its mode's name (None when
    that cannot say them all: a belief's file)."""
    import re

    from integration.benchmark import SPEC_KEYS
    if episode.get("spec"):
        spec = {k: episode["spec"].get(k) for k in SPEC_KEYS}
        if "+belief" not in mode:          # a mode without a belief ran from scratch, whatever today's default
            spec["belief"] = "none"
        spec["see_goal"] = "+stop-on-belief" not in mode
        spec["inspect"] = "+inspect" in mode   # likewise for inspection
        return spec
    m = re.fullmatch(r"(\w+)\+(\w+)(\+belief)?(\+inspect)?_replans(\d+)(?:_disturb(\d+))?", mode)
    if m is None or m.group(3):
        return None
    return {"grounding": m.group(1), "policy": m.group(2), "replans": int(m.group(5)),
            "disturb": int(m.group(6)) if m.group(6) else None, "belief": "none", "inspect": False, "see_goal": True}


def to_record(out: Path) -> list[dict]:
    """The rerun jobs of OUT's failed episodes and of the first success of each task and mode, those
    without a recording or a rerun result yet."""
    from integration.benchmark import load_episodes
    jobs = []
    for mode, tasks in sorted(load_episodes(out).items()):
        for task, episodes in sorted(tasks.items()):
            episodes = sorted(episodes, key=lambda ep: ep["seed"])
            first = next((ep for ep in episodes if ep.get("success")), None)
            for ep in episodes:
                if ep.get("success") and ep is not first:
                    continue
                path = recording_path(out, mode, task, ep["seed"])
                if path.is_file() or path.with_suffix(".json").is_file():
                    continue
                spec = spec_of(ep, mode)
                if spec is None:
                    print(f"  {mode} {task} seed {ep['seed']}: its file does not say how it ran: not recorded")
                    continue
                logs = log_dir(out, mode, task, ep["seed"])
                jobs.append({**spec, "task": task, "seed": ep["seed"], "mode": mode, "path": str(path),
                             "logs": None if (logs / "log.jsonl").is_file() else str(logs),
                             "success": bool(ep.get("success")), "cause": ep.get("cause")})
    return jobs




def _record_job(job: dict) -> dict:
    """Rerun one episode with a Meshcat recording (and its logs where asked); writes <seed>.json
    beside the recording with the rerun's outcome; never raises."""
    import time
    import traceback

    from common.files import atomic_write_json
    from integration.benchmark import episode_config
    from integration.episode import quiet_drake, run_episode
    from sim.viewer import recording_meshcat
    quiet_drake()
    path = Path(job["path"])
    t = time.perf_counter()
    try:
        spec, config = episode_config(job)
        r = run_episode(spec, config, out=job["logs"], record=path, meshcat=recording_meshcat()).to_dict()
        rerun = {"success": r["success"], "cause": r["cause"], "reason": r["reason"], "actions": r["actions"]}
    except Exception as err:   # an episode that crashed crashes again: the page says so
        rerun = {"success": False, "cause": "error", "reason": f"{type(err).__name__}: {err}",
                 "traceback": traceback.format_exc()[-2000:]}
    rerun.update(same=rerun["success"] == job["success"] and rerun["cause"] == job["cause"],
                 recording=path.is_file(), wall_seconds=round(time.perf_counter() - t, 3))
    atomic_write_json(path.with_suffix(".json"), rerun)
    return {**job, "rerun": rerun}


def record_failures(out: Path, pool=None) -> int:
    """Record OUT's failures and first successes (`to_record`) with `pool` (common.pool; default: here,
    one at a time); returns how many ran."""
    from common.pool import PoolConfig, run_jobs
    jobs = to_record(Path(out))
    if not jobs:
        return 0
    print(f"recording {len(jobs)} episodes (failures and the first success of each task and mode)", flush=True)
    for r in run_jobs(_record_job, jobs, pool or PoolConfig(), "recordings"):
        if not r["rerun"]["same"]:
            print(f"  {r['mode']} {r['task']} seed {r['seed']}: the rerun ended "
                  f"{'in success' if r['rerun']['success'] else r['rerun']['cause']}, the run "
                  f"{'in success' if r['success'] else r['cause']}", flush=True)
    return len(jobs)


# --- one episode's detail ------------------------------------------------------------------------
def _verdict(m: dict) -> dict:
    if m["effects_hold"] and m["plan_valid"]:
        return {"text": "effects hold; plan goes on", "cls": "good"}
    if m["effects_hold"]:
        return {"text": "effects hold; the rest of the plan no longer reaches the goal", "cls": "bad"}
    return {"text": f"effects do not hold: missing {' '.join(m['missing']) or '-'}; still true "
                    f"{' '.join(m['unexpected']) or '-'}", "cls": "bad"}


def log_sections(events: list[dict]) -> list[dict]:
    """A detail's sections from an episode's log: plans, steps (outcome and monitor verdict), events,
    the belief's doubtful atoms and the inspections (the last two only when the log has them)."""
    sections = []
    plans = [e for e in events if e["event"] == "plan"]
    if plans:
        sections.append({"title": "Plans", "kind": "table", "headers": ["#", "planner", "status", "ms", "plan"],
                         "rows": [[i, p["planner"], p["status"], round(p["seconds"] * 1000, 1),
                                   " ".join(p["plan"]) if p["plan"] else {"text": p.get("message") or "none",
                                                                          "cls": "bad"}]
                                  for i, p in enumerate(plans, 1)]})
    steps, last, other = [], None, []
    for e in events:
        kind = e["event"]
        if kind == "action":
            last = {"step": e["step"], "action": e["action"], "outcome": "", "keypoints": "", "seconds": "",
                    "monitor": ""}
            steps.append(last)
        elif kind == "outcome" and last is not None:
            last["outcome"] = ({"text": "done", "cls": "good"} if e["completed"] else
                               {"text": f"failed ({e['cause']}: {e['message']})", "cls": "bad"})
            last.update(keypoints=e["keypoints"], seconds=f"{e['seconds']:.1f} / {e['sim_seconds']:.1f}")
        elif kind == "monitor":
            if e["action"] is not None and last is not None and not last["monitor"]:
                last["monitor"] = _verdict(e)
            else:
                other.append([e["sim_time"], "monitor", _verdict(e)["text"] + " (after the disturbance)"])
        elif kind == "replan":
            other.append([e["sim_time"], f"replan {e['count']}/{e['budget']}", e["reason"]])
        elif kind == "disturbance":
            other.append([e["sim_time"], "disturbance", e["what"]])
        elif kind == "unconfirmed":
            other.append([e["sim_time"], "goal not seen", f"the reading says {e['reading']}"])
        elif kind == "repair":
            other.append([e["sim_time"], f"repair (state {e['rank']})",
                          f"{' '.join(e['flipped'])}: {'a plan' if e['solved'] else 'no plan'}"])
        elif kind == "end":
            other.append([e["sim_time"], "end", "success" if e["success"] else f"{e['cause']}: {e['reason']}"])
    if steps:
        sections.append({"title": "Actions", "kind": "table",
                         "headers": ["step", "action", "outcome", "keypoints", "wall / sim s", "monitor"],
                         "rows": [[s["step"], s["action"], s["outcome"], s["keypoints"], s["seconds"], s["monitor"]]
                                  for s in steps]})
    if other:
        sections.append({"title": "Events", "kind": "table", "headers": ["sim s", "event", "what"], "rows": other})
    readings = [e for e in events if e["event"] == "grounding" and "doubtful" in e]
    if readings:
        sections.append({"title": "Belief: doubtful atoms after each reading", "kind": "table",
                         "headers": ["reading", "view", "sim s", "doubtful (probability)"],
                         "rows": [[e["index"], e["view"], e["sim_time"],
                                   ", ".join(f"{a} {p:.2f}" for a, p in sorted(e["doubtful"].items(),
                                                                                key=lambda t: abs(t[1] - 0.5)))
                                   or "none"] for e in readings]})
    looks = [e for e in events if e["event"] == "inspection"]
    if looks:
        rows = []
        for e in looks:
            after = e.get("after") or {}
            change = ", ".join(f"{a} {p:.2f} -> {after[a]:.2f}" if a in after else f"{a} {p:.2f}"
                               for a, p in e["atoms"].items())
            rows.append([e["sim_time"], " ".join(e["objects"]), e["what"], "yes" if e.get("moved") else "no", change])
        sections.append({"title": "Inspections", "kind": "table",
                         "headers": ["sim s", "objects", "what", "moved", "atom: before -> after"], "rows": rows})
    return sections


def episode_detail(out: Path, mode: str, task: str, ep: dict) -> list[dict]:
    """The sections of one episode's detail (links relative to OUT)."""
    from integration.artifacts import read_log
    seed = ep["seed"]
    logs, rec = log_dir(out, mode, task, seed), recording_path(out, mode, task, seed)
    secs = ep.get("seconds") or {}
    fields = [["task", task], ["seed", seed], ["mode", mode], ["range", ep.get("range", "")],
              ["outcome", {"text": outcome(ep), "cls": "good" if ep.get("success") else "bad"}],
              ["cause", ep.get("cause") or "-"], ["reason", ep.get("reason") or "-"],
              ["actions / steps done / replans", f"{ep.get('actions', 0)} / {ep.get('steps_done', 0)} / "
                                                 f"{ep.get('replans', 0)}"],
              ["false success", "yes" if ep.get("false_success") else "no"],
              ["wall s", f"{ep.get('wall_seconds', 0):.2f}"], ["simulated s", f"{ep.get('sim_seconds', 0):.2f}"]]
    if secs:
        fields.append(["time split (s)", ", ".join(f"{k} {v:.2f}" for k, v in secs.items())])
    if ep.get("inspections"):
        fields.append(["inspections", ep["inspections"]])
    if ep.get("truth_reads"):
        fields.append(["truth reads", ", ".join(f"{k} {v}" for k, v in ep["truth_reads"].items())])
    sections = [{"title": "", "kind": "fields", "items": fields}]
    if ep.get("traceback"):
        sections.append({"title": "Crash", "kind": "pre", "text": ep["traceback"], "cls": "bad"})
    if (logs / "log.jsonl").is_file():
        sections += log_sections(read_log(logs / "log.jsonl"))
    else:
        if ep.get("plans"):
            sections.append({"title": "Plans", "kind": "list", "items": [" ".join(p) for p in ep["plans"]]})
        sections.append({"title": "Log", "kind": "pre",
                         "text": "no log kept for this episode: the benchmark keeps every episode's with --logs, "
                                 "and the recording rerun (--record-failures) writes those of failures and of the "
                                 "first success of each task"})
    if (logs / "storyboard.png").is_file():
        sections.append({"title": "Storyboard (front camera before | after each action)", "kind": "image",
                         "src": href(logs.relative_to(out) / "storyboard.png"), "alt": f"{task} seed {seed}"})
    rerun = _read(rec.with_suffix(".json"))
    if rec.is_file():
        sections.append({"title": "Recording (Meshcat; drag to turn, scroll to zoom)", "kind": "recording",
                         "src": href(rec.relative_to(out))})
    if rerun is not None and not rerun.get("same", True):
        sections.append({"title": "Rerun", "kind": "pre", "cls": "bad",
                         "text": f"the recording's rerun ended {'in success' if rerun['success'] else rerun['cause']}"
                                 f" ({rerun.get('reason', '')}): not as this episode did"})
    elif rerun is not None and not rerun.get("recording"):
        sections.append({"title": "Recording", "kind": "pre", "text": f"none: the rerun crashed too "
                                                                      f"({rerun.get('reason', '')})"})
    links = [["episode file", href(Path("episodes", mode, task, f"{seed}.json"))]]
    if (logs / "log.jsonl").is_file():
        links.append(["log.jsonl", href(logs.relative_to(out) / "log.jsonl")])
    if rec.is_file():
        links.append(["recording", href(rec.relative_to(out))])
    sections.append({"title": "Files", "kind": "links", "items": links})
    return sections


def _read(path: Path):
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None


# --- the page ------------------------------------------------------------------------------------
COLUMNS = [Column("task", "task"), Column("seed", "seed", True), Column("mode", "mode"), Column("outcome", "outcome"),
           Column("cause", "cause"), Column("actions", "actions", True), Column("replans", "replans", True),
           Column("seconds", "wall s", True), Column("recorded", "recording")]


def page(out: str | Path, results: dict | None = None) -> Path:
    """Write OUT/index.html of a benchmark run from its episode files, logs and recordings
    (`results`: `integration.benchmark.report`'s, rebuilt when None)."""
    from integration.benchmark import _rank, load_episodes, report, shown_tasks
    from sim.tasks import composition_names, task_names
    out = Path(out)
    results = report(out) if results is None else results
    data = load_episodes(out)
    order = task_names() + composition_names()
    modes, tasks = list(results), shown_tasks(results, order)
    runs = [r for m in modes for r in read_runs(out / "episodes" / m / RUNS_FILE)]
    runs, checkpoints = provenance(runs)
    if not runs:      # a folder of an earlier version: its commands only
        runs = [{"command": c} for m in modes if (out / "episodes" / m / "command.txt").is_file()
                for c in (out / "episodes" / m / "command.txt").read_text().splitlines() if c.strip()]
    cell = lambda s: "-" if s is None else (f"{s['successes']}/{s['episodes']} ({s['rate']:.0%}, "     # noqa: E731
                                            f"{s['wilson95'][0]:.2f}-{s['wilson95'][1]:.2f})")
    tables = [Table("Success per task and mode", ["task"] + modes,
                    [[t] + [cell(results[m].get(t)) for m in modes] for t in tasks],
                    "successes/episodes (rate, 95% Wilson interval)")]
    for m in modes:
        rows = []
        for t in tasks:
            s = results[m].get(t)
            if s is None:
                continue
            rows.append([t, f"{s['successes']}/{s['episodes']}", f"{s['rate']:.0%}",
                         f"{s['wilson95'][0]:.2f}-{s['wilson95'][1]:.2f}", f"{s['first_try']}/{s['episodes']}",
                         " ".join(f"{x:.2f}" for x in s["success_after_k"]) or "-",
                         f"{s['replans_mean']:.2f} / {s['replans_max']}", s["false_successes"],
                         f"{s['wall_seconds_mean']:.1f}",
                         ", ".join(f"{k}: {v}" for k, v in sorted(s["failures"].items())) or "-"])
        tables.append(Table(f"{m}: per task", ["task", "success", "rate", "95% interval", "first try",
                                              "after k = 1, 2, ...", "replans mean / max", "false successes",
                                              "wall s / episode", "failures"], rows, folded=True))
    charts = [Chart("success rate per task and mode (95% Wilson interval)", "bars", tasks,
                    {m: [None if results[m].get(t) is None else
                         [results[m][t]["rate"], *results[m][t]["wilson95"]] for t in tasks] for m in modes},
                    ylabel="success rate")]
    for m in modes:
        longest = max((len(results[m][t]["success_after_k"]) for t in tasks if t in results[m]), default=0)
        if longest:
            charts.append(Chart(f"success after k: {m}", "lines", [str(k) for k in range(1, longest + 1)],
                                {t: results[m][t]["success_after_k"] + [None] * (longest - len(results[m][t]["success_after_k"]))
                                 for t in tasks if t in results[m]}, ylabel="k (plan steps completed)"))
    causes = sorted({c for m in modes for t in tasks for c in results[m].get(t, {}).get("failures", {})})
    charts.append(Chart("failure causes (episodes)", "counts", causes,
                        {m: [sum(results[m].get(t, {}).get("failures", {}).get(c, 0) for t in tasks) for c in causes]
                         for m in modes}))
    rows, details = [], {}
    for m, by_task in sorted(data.items()):
        for t, eps in sorted(by_task.items(), key=lambda kv: _rank(kv[0], order)):
            for ep in sorted(eps, key=lambda ep: ep["seed"]):
                key = f"{m}/{t}/{ep['seed']}"
                rows.append({"key": key, "task": t, "seed": ep["seed"], "mode": m, "outcome": outcome(ep),
                             "cause": ep.get("cause") or "", "actions": ep.get("actions", 0),
                             "replans": ep.get("replans", 0), "seconds": round(ep.get("wall_seconds", 0.0), 2),
                             "recorded": "yes" if recording_path(out, m, t, ep["seed"]).is_file() else ""})
                details[key] = episode_detail(out, m, t, ep)
    links = [(name, name) for name in ("results.md", "results.json", "success.png", "success_after_k.png")
             if (out / name).is_file()]
    recorded = sum(r["recorded"] == "yes" for r in rows)
    note = (f"{len(rows)} episodes in {len(modes)} mode(s). Success: the goal holds per the grounding and per the "
            "simulator. Open a row for its detail. " +
            (f"{recorded} episodes (failures and each task and mode's first success) have a Meshcat recording."
             if recorded else "No recordings: python -m integration.report OUT --record-failures makes them."))
    path = write_page(out, Page("Chained-plan benchmark: " + out.resolve().name, runs, checkpoints, tables,
                                charts, COLUMNS, rows, links, note), details)
    return path


# --- comparison ------------------------------------------------------------------------------------
def compare(dirs: list[Path], out: Path) -> Path:
    """A page of the (task, seed) episodes every run in `dirs` holds, a column per run and mode with its
    outcome, and whether it changed; links to each run's own page. ValueError when they share none."""
    import time

    from common.page import code_version, machine
    from integration.benchmark import load_episodes
    loaded = [load_episodes(d) for d in dirs]
    names = _labels(dirs)
    columns, cells = [], []          # one column per (run, mode)
    for i, data in enumerate(loaded):
        for mode in sorted(data):
            columns.append((i, mode))
            cells.append({(t, ep["seed"]): ep for t, eps in data[mode].items() for ep in eps})
    if len(columns) < 2:
        raise ValueError("the runs hold fewer than two modes between them: nothing to compare")
    common = sorted(set.intersection(*[set(c) for c in cells]))
    if not common:
        raise ValueError("the runs share no (task, seed) episode: compare runs on the same seeds")
    cols = [Column("task", "task"), Column("seed", "seed", True)]
    cols += [Column(f"c{j}", f"{names[i]}: {mode}") for j, (i, mode) in enumerate(columns)]
    cols += [Column("outcome", "changed")]
    rows, details = [], {}
    for t, seed in common:
        eps = [c[(t, seed)] for c in cells]
        states = [outcome(ep) + (f" ({ep.get('cause')})" if not ep.get("success") else "") for ep in eps]
        changed = len({ep.get("success") for ep in eps}) > 1
        key = f"{t}/{seed}"
        rows.append({"key": key, "task": t, "seed": seed, **{f"c{j}": s for j, s in enumerate(states)},
                     "outcome": "changed" if changed else "same"})
        items = []
        for j, (i, mode) in enumerate(columns):
            target = os.path.relpath(dirs[i] / "index.html", out)
            items.append([f"{names[i]}: {mode}: {states[j]}",
                          "/".join(quote(p) for p in Path(target).parts) + "#" + quote(f"{mode}/{t}/{seed}", safe="")])
        details[key] = [{"title": "In each run's page", "kind": "links", "items": items},
                        {"title": "", "kind": "table", "headers": ["run: mode", "outcome", "reason", "actions",
                                                                  "replans", "wall s"],
                         "rows": [[f"{names[i]}: {mode}", states[j], ep.get("reason") or "-", ep.get("actions", 0),
                                   ep.get("replans", 0), f"{ep.get('wall_seconds', 0):.1f}"]
                                  for j, ((i, mode), ep) in enumerate(zip(columns, eps))]}]
    summary = []
    for j, (i, mode) in enumerate(columns):
        k = sum(bool(cells[j][key].get("success")) for key in common)
        summary.append([f"{names[i]}: {mode}", f"{k}/{len(common)}", f"{k / len(common):.0%}"])
    changed = sum(r["outcome"] == "changed" for r in rows)
    tasks = sorted({t for t, _ in common})
    chart = Chart("success rate on the shared episodes", "bars", tasks,
                  {f"{names[i]}: {mode}": [_rate([cells[j][(t, s)] for (tt, s) in common if tt == t]) for t in tasks]
                   for j, (i, mode) in enumerate(columns)}, ylabel="success rate")
    runs = [{"command": f"python -m integration.report {' '.join(map(str, dirs))} --out {out}",
             "code": code_version(), "machine": machine(), "time": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime())}]
    page_ = Page("Benchmark comparison", runs, [], [Table("Success on the shared episodes", ["run: mode", "success",
                                                                                             "rate"], summary,
                                                          f"{changed} of {len(common)} episodes changed outcome.")],
                 [chart], cols, rows, [], "Filter 'changed' for the episodes whose outcome differs; open a row for "
                                          "links to its detail in each run's page.", outcomes=("changed", "same"))
    return write_page(out, page_, details)


def _rate(eps: list[dict]) -> list[float]:
    from common.stats import wilson
    k, n = sum(bool(e.get("success")) for e in eps), len(eps)
    return [k / n, *wilson(k, n)]


def _labels(dirs: list[Path]) -> list[str]:
    names = [d.resolve().name for d in dirs]
    return names if len(set(names)) == len(names) else [f"run {i + 1}" for i in range(len(dirs))]


def main(argv: list[str] | None = None) -> int:
    from common.pool import add_pool_flags, pool_config
    from common.report import fail
    ap = command_parser(__doc__, prog="python -m integration.report", epilog=1)
    ap.add_argument("dirs", nargs="+", metavar="DIR", help="a benchmark's --out (several: a comparison page)")
    ap.add_argument("--out", metavar="CMP", help="with several DIRs: the comparison page's folder "
                                                 "(default DIR1/compare)")
    ap.add_argument("--record-failures", action="store_true",
                    help="one DIR: first record its failures and first successes that have no recording")
    add_pool_flags(ap, workers=1)
    args = ap.parse_args(argv)
    dirs = [Path(d) for d in args.dirs]
    for d in dirs:
        if not (d / "episodes").is_dir() or not any((d / "episodes").glob("*/*/*.json")):
            return fail(f"{d}: no benchmark episodes (expected {d}/episodes/<mode>/<task>/<seed>.json)")
    if len(dirs) == 1:
        if args.out:
            return fail("--out names a comparison's folder: give two or more DIRs (one DIR's page is DIR/index.html)")
        from integration.episode import quiet_drake
        quiet_drake()
        if args.record_failures:
            record_failures(dirs[0], pool_config(args))
        print(f"wrote {page(dirs[0])}")
        return 0
    if args.record_failures:
        return fail("--record-failures records one DIR at a time")
    out = Path(args.out) if args.out else dirs[0] / "compare"
    try:
        path = compare(dirs, out)
    except ValueError as err:
        return fail(err)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

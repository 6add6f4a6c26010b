"""The report of a `policy.evaluate` run: per-action success with Wilson intervals beside the thesis's
table 5.7, per task, failure causes, a plot, and the run's executor in words.
"""
from __future__ import annotations

import json
from pathlib import Path

from common.seeds import TRIAL_RANGES, split_of
from common.stats import wilson
from policy.evaluate.trials import ACTIONS, EXPERT, BadInput, load

CONFIG_FILE = "config.json"


DATASET_FILE = "dataset.json"


def executor_options(config: dict) -> dict:
    """The `ExecutorConfig` fields a run set (its config's "executor")."""
    return dict(config.get("executor", {}))


TARGET = 0.90


THESIS = {"push": (5, 10), "slide-on": (6, 10), "pick": (1, 10), "put-in": (0, 10), "pour": (0, 10)}
"""Thesis table 5.7: closed-loop successes out of 10 of its learned policy; the other actions were
reported at no more than 4/10 each, without a number."""


def load_trials(out: Path) -> dict[str, list[dict]]:
    """action -> its trial results (by trial index), from OUT/trials."""
    found: dict[str, list[dict]] = {}
    for path in sorted((out / "trials").glob("*/*.json")):
        try:
            r = json.loads(path.read_text())
        except (json.JSONDecodeError, OSError):
            continue
        found.setdefault(path.parent.name, []).append(r)
    for trials in found.values():
        trials.sort(key=lambda r: r.get("trial", 0))
    return found


def summarise(trials: list[dict]) -> dict:
    done = [t for t in trials if t.get("status") == "ok"]
    n, k = len(done), sum(bool(t["success"]) for t in done)
    causes: dict[str, int] = {}
    for t in done:
        if not t["success"]:
            causes[t.get("cause") or "unknown"] = causes.get(t.get("cause") or "unknown", 0) + 1
    prefix: dict[str, int] = {}
    for t in trials:
        for f in t.get("prefix_failures", []):
            prefix[f["cause"]] = prefix.get(f["cause"], 0) + 1
    secs = [t["trial_wall_seconds"] for t in trials if "trial_wall_seconds" in t]
    per_task: dict[str, list[int]] = {}
    for t in done:
        per_task.setdefault(t["task"], [0, 0])
        per_task[t["task"]][0] += bool(t["success"])
        per_task[t["task"]][1] += 1
    return {"trials": n, "successes": k, "rate": k / n if n else None, "wilson95": list(wilson(k, n)),
            "failures": dict(sorted(causes.items(), key=lambda kv: -kv[1])), "prefix_failures": prefix,
            "prefix_failed_trials": sum(t.get("status") == "prefix_failed" for t in trials),
            "errors": sum(t.get("status") == "error" for t in trials),
            "keypoints_mean": (sum(t["keypoints"] or 0 for t in done) / n) if n else None,
            "wall_seconds_mean": sum(secs) / len(secs) if secs else None,
            "policy_seconds_mean": (sum(t["policy_seconds"] for t in done) / n) if n else None,
            "per_task": per_task}


def thesis_cell(action: str) -> str:
    if action in THESIS:
        k, n = THESIS[action]
        return f"{k}/{n}"
    return "≤4/10¹"


def report(out: Path, config: dict, command: str, json_path: Path | None = None,
           dataset: dict | None = None) -> dict:
    """Rebuild results.json, results.md and success.png from the trial files present."""
    from common.files import atomic_write_text
    trials = load_trials(out)
    table = config["action_tasks"]
    per_action = {a: summarise(trials.get(a, [])) for a in ACTIONS if table.get(a) or trials.get(a)}
    success = {a: s["rate"] for a, s in per_action.items() if s["rate"] is not None}
    rates = list(success.values())
    recordings = {a: {kind: str(Path("recordings", a, f"{kind}.html"))
                      for kind in ("success", "failure") if (out / "recordings" / a / f"{kind}.html").is_file()}
                  for a in ACTIONS}
    results = {"success": success, "mean_success": sum(rates) / len(rates) if rates else None,
               "checkpoint": config["checkpoint"], "checkpoint_sha256_16": config["checkpoint_id"],
               "command": command, "seed_base": config["seed_base"],
               "range": config.get("range") or split_of(config["seed_base"], TRIAL_RANGES),
               "executor": executor_options(config),
               "fine": config.get("fine"), "locator": config.get("locator"),
               "locator_refine": config.get("locator_refine", False),
               "locator_stand": config.get("locator_stand", 0.0), "target": TARGET,
               "not_used": [a for a in ACTIONS if not table.get(a)], "action_tasks": table,
               "per_action": per_action, "thesis_table_5_7": {a: thesis_cell(a).rstrip("¹") for a in ACTIONS},
               "recordings": {a: r for a, r in recordings.items() if r},
               "trials": [t for a in ACTIONS for t in trials.get(a, [])]}
    saved = out / DATASET_FILE    # the last --data run's metrics stay in the report of later runs
    if dataset is not None:
        atomic_write_text(saved, json.dumps(dataset, indent=1, default=float))
    elif saved.is_file():
        dataset = json.loads(saved.read_text())
    if dataset is not None:
        results["dataset"] = dataset
    text = json.dumps(results, indent=1, default=float)
    atomic_write_text(out / "results.json", text)
    if json_path is not None:
        atomic_write_text(Path(json_path), text)
    atomic_write_text(out / "results.md", markdown(results))
    plot(results, out / "success.png")
    page(out, results)
    return results


RUNS_FILE = "runs.jsonl"      # what made OUT's trials: command, code, machine, checkpoints (common.page.add_run)


def trial_outcome(t: dict) -> str:
    if t.get("status") == "prefix_failed":
        return "prefix_failed"
    if t.get("status") == "error" or t.get("cause") in ("error", "bad_input"):
        return "error"
    return "success" if t.get("success") else "failure"


def trial_detail(t: dict) -> list[dict]:
    """The sections of one trial's detail (links relative to OUT)."""
    from common.page import href
    fields = [["action", t.get("action", t.get("action_name"))], ["task", t.get("task")], ["seed", t.get("seed")],
              ["attempt", t.get("attempt", "-")],
              ["outcome", {"text": trial_outcome(t), "cls": "good" if t.get("success") else "bad"}],
              ["cause", t.get("cause") or "-"], ["the policy said done", "yes" if t.get("completed") else "no"],
              ["keypoints", t.get("keypoints")], ["missing effects", " ".join(t.get("missing") or []) or "-"],
              ["unexpected effects", " ".join(t.get("unexpected") or []) or "-"],
              ["policy s / trial s / simulated s", f"{t.get('policy_seconds', 0)} / {t.get('trial_wall_seconds', 0)} / "
                                                   f"{t.get('sim_seconds', 0)}"]]
    sections = [{"title": "", "kind": "fields", "items": fields}]
    if t.get("prefix"):
        sections.append({"title": "The expert's prefix", "kind": "list", "items": t["prefix"]})
    if t.get("message"):
        sections.append({"title": "Crash" if trial_outcome(t) == "error" else "Message", "kind": "pre",
                         "text": t["message"], "cls": "bad" if not t.get("success") else ""})
    if t.get("prefix_failures"):
        sections.append({"title": "Attempts whose expert prefix failed (retried with the next seed)", "kind": "table",
                         "headers": ["attempt", "seed", "cause", "message"],
                         "rows": [[f["attempt"], f["seed"], f["cause"], f["message"]] for f in t["prefix_failures"]]})
    if t.get("recording"):
        src = href(Path("recordings", t.get("action_name", ""), Path(t["recording"]).name))
        sections.append({"title": "Recording (Meshcat)", "kind": "recording", "src": src})
    elif t.get("recording_error"):
        sections.append({"title": "Recording", "kind": "pre", "text": t["recording_error"]})
    return sections


def page(out: Path, results: dict) -> Path:
    """Write OUT/index.html (common.page): the run, per-action success, failure causes and a row per trial."""
    from common.page import Chart, Column, Page, Table, provenance, read_runs, write_page
    per = results["per_action"]
    runs, checkpoints = provenance(read_runs(out / RUNS_FILE))
    runs = runs or [{"command": results["command"]}]
    actions = [a for a in ACTIONS if a in per]
    mean = "-" if results["mean_success"] is None else f"{results['mean_success']:.1%}"
    rows = []
    for a in actions:
        s = per[a]
        lo, hi = s["wilson95"]
        rows.append([a, ", ".join(results["action_tasks"].get(a, [])) or "not used", f"{s['successes']} / {s['trials']}",
                     "-" if s["rate"] is None else f"{s['rate']:.0%}", f"{lo:.2f}-{hi:.2f}" if s["trials"] else "-",
                     ", ".join(f"{c}: {n}" for c, n in s["failures"].items()) or "-", _prefix(s), thesis_cell(a)])
    table = Table("Success per action", ["action", "tasks", "successes / trials", "rate", "95% interval",
                                         "failure causes", "expert-prefix retries", "thesis (table 5.7)"], rows,
                  f"mean over actions: {mean}; target {TARGET:.0%}. " + executor_text(results))
    bars = Chart("closed-loop success per action (95% Wilson interval)", "bars", actions,
                 {"success": [[per[a]["rate"], *per[a]["wilson95"]] if per[a]["trials"] else None for a in actions]},
                 ylabel="success rate")
    causes = sorted({c for a in actions for c in per[a]["failures"]})
    counts = Chart("failure causes (trials)", "counts", causes,
                   {a: [per[a]["failures"].get(c, 0) for c in causes] for a in actions if per[a]["failures"]})
    columns = [Column("action", "action"), Column("trial", "trial", True), Column("seed", "seed", True),
               Column("task", "task"), Column("outcome", "outcome"), Column("cause", "cause"),
               Column("keypoints", "keypoints", True), Column("seconds", "trial s", True),
               Column("recorded", "recording")]
    trial_rows, details = [], {}
    for t in results["trials"]:
        key = f"{t.get('action_name')}/{t.get('trial')}"
        trial_rows.append({"key": key, "action": t.get("action_name"), "trial": t.get("trial"), "seed": t.get("seed"),
                           "task": t.get("task"), "outcome": trial_outcome(t), "cause": t.get("cause") or "",
                           "keypoints": t.get("keypoints"), "seconds": t.get("trial_wall_seconds"),
                           "recorded": "yes" if t.get("recording") else ""})
        details[key] = trial_detail(t)
    links = [(n, n) for n in ("results.md", "results.json", "success.png") if (out / n).is_file()]
    note = (f"{len(trial_rows)} trials of checkpoint {results['checkpoint']} (seeds {results['seed_base']} + trial, "
            f"the {results.get('range')} range). A trial: the expert executes the plan up to the action, the policy "
            "the action; success: its PDDL effects hold in the simulator.")
    return write_page(out, Page("Closed-loop policy evaluation: " + out.resolve().name, runs, checkpoints, [table],
                                [bars, counts], columns, trial_rows, links, note,
                                outcomes=("success", "failure", "error", "prefix_failed"), rows_title="Trials"), details)


def markdown(results: dict) -> str:
    per, table = results["per_action"], results["action_tasks"]
    lines = ["# Closed-loop success per action", "",
             f"`{results['command']}`", "",
             f"Checkpoint `{results['checkpoint']}` (sha256 {results['checkpoint_sha256_16']}). A trial: the "
             "expert executes the task's plan up to the action's first occurrence, then the policy executes "
             "the action through `PolicyExecutor`; success = the action's PDDL add and delete effects hold in "
             "the simulator's symbolic state afterwards. Tasks are taken round-robin; seeds "
             f"{results['seed_base']} + trial (the {results.get('range')} range; + 100,000 per retry of a failed expert "
             "prefix, counted apart). "
             + executor_text(results)
             + f"Target: {TARGET:.0%}. Interval: 95% Wilson.", "",
             "| action | tasks | successes / trials | rate | 95% interval | main failure causes | expert-prefix "
             "retries | thesis (table 5.7) |",
             "|---|---|---|---|---|---|---|---|"]
    for a in ACTIONS:
        if not table.get(a) and a not in per:
            lines.append(f"| {a} | not used | - | - | - | - | - | {thesis_cell(a)} |")
            continue
        s = per[a]
        tasks = ", ".join(table.get(a, [])) or "not used"
        if s["trials"] == 0:
            ran = s["prefix_failed_trials"] or s["errors"]
            lines.append(f"| {a} | {tasks} | {'0 / 0' if ran else 'not run'} | - | - | - | {_prefix(s)} | "
                         f"{thesis_cell(a)} |")
            continue
        fails = ", ".join(f"{c}: {n}" for c, n in list(s["failures"].items())[:3]) or "-"
        lo, hi = s["wilson95"]
        lines.append(f"| {a} | {tasks} | {s['successes']} / {s['trials']} | {s['rate']:.0%} | {lo:.0%}-{hi:.0%} | "
                     f"{fails} | {_prefix(s)} | {thesis_cell(a)} |")
    mean = results["mean_success"]
    lines += ["", f"Mean over actions: {'-' if mean is None else f'{mean:.1%}'}"
              f"{'' if not results['not_used'] else '; not used by the tasks: ' + ', '.join(results['not_used'])}.",
              "", "¹ The thesis's table 5.7 reports closed-loop successes out of 10 for push (5), slide-on (6), "
              "pick (1), put-in (0) and pour (0); it gives no number for the other actions, only that each "
              "reached at most 4/10.", ""]
    if results.get("recordings"):
        lines += ["## Recordings (Meshcat HTML)", ""]
        for a, r in results["recordings"].items():
            lines.append(f"- {a}: " + ", ".join(f"[{k}]({p})" for k, p in r.items()))
        lines.append("")
    d = results.get("dataset")
    if d is not None:
        lines += ["## Dataset metrics (thesis table 5.7)", ""]
        if isinstance(d, str):
            lines += [d, ""]
        else:
            lines += ["| action | loss | keypoint loss | n | median error at keypoints: translation (cm) | "
                      "of it vertical (cm) | rotation (deg) | first keypoint: translation (cm) | rotation (deg) |",
                      "|---|---|---|---|---|---|---|---|---|"]
            for a in ACTIONS:
                if a in d:
                    m = d[a]
                    errs = " | ".join(f"{m[k]:.2f}" if k in m else "-" for k in (
                        "translation_cm", "height_cm", "rotation_deg", "first_translation_cm", "first_rotation_deg"))
                    lines.append(f"| {a} | {m['loss']:.4f} | {m['loss_keypoints']:.4f} | {m['n']} | {errs} |")
            lines.append("")
    lines += ["## Per task", "", "| action | task | successes / trials |", "|---|---|---|"]
    for a, s in per.items():
        for t, (k, n) in s["per_task"].items():
            lines.append(f"| {a} | {t} | {k} / {n} |")
    return "\n".join(lines) + "\n"


def _prefix(s: dict) -> str:
    n = sum(s["prefix_failures"].values())
    text = "-" if not n else f"{n} ({', '.join(f'{c}: {k}' for c, k in s['prefix_failures'].items())})"
    if s["prefix_failed_trials"]:
        text += f"; {s['prefix_failed_trials']} trial(s) never reached the action"
    return text


def plot(results: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from common.figures import save_figure
    per = results["per_action"]
    actions = [a for a in ACTIONS if a in per]
    fig, ax = plt.subplots(figsize=(max(7.0, 0.6 * len(actions) + 4), 4.2))
    xs = range(len(actions))
    rates = [per[a]["rate"] or 0.0 for a in actions]
    lo = [max(0.0, r - per[a]["wilson95"][0]) if per[a]["trials"] else 0.0 for r, a in zip(rates, actions)]
    hi = [max(0.0, per[a]["wilson95"][1] - r) if per[a]["trials"] else 0.0 for r, a in zip(rates, actions)]
    ax.bar(xs, rates, 0.6, yerr=[lo, hi], capsize=2, color="tab:blue", label="this policy (95% Wilson)")
    tx = [i for i, a in enumerate(actions) if a in THESIS]
    ax.scatter(tx, [THESIS[actions[i]][0] / THESIS[actions[i]][1] for i in tx], marker="_", s=300, color="tab:red",
               zorder=3, label="thesis table 5.7")
    ax.axhline(TARGET, color="gray", lw=0.8, ls="--", label=f"target {TARGET:.0%}")
    for i, a in enumerate(actions):
        ax.text(i, 1.02, f"{per[a]['successes']}/{per[a]['trials']}", ha="center", fontsize=7)
    ax.set_xticks(list(xs))
    ax.set_xticklabels(actions, rotation=45, ha="right", fontsize=8)
    ax.set_ylim(0, 1.1)
    ax.set_ylabel("closed-loop success")
    ax.set_title(f"{Path(str(results['checkpoint'])).name}: success per action", fontsize=9)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    fig.tight_layout()
    save_figure(fig, path)


def dataset_metrics(checkpoint: str, cache: str) -> dict | str:
    """{action: {loss, loss_keypoints, n, median keypoint errors}} on a test cache (`policy.train.dataset_losses`), or
    the reason there are none."""
    if checkpoint == EXPERT:
        return "The expert has no network: no dataset metrics (--data is ignored for CHECKPOINT expert)."
    if not Path(cache).exists():
        raise BadInput(f"--data {cache}: no such cache")
    policy = load(checkpoint)
    try:
        from policy.train.trainer import dataset_losses
    except ImportError as err:
        raise BadInput(f"--data: policy.train.dataset_losses is not available ({err})") from None
    from sim.dataset import DatasetError
    net = getattr(policy, "net", None) or getattr(policy, "model", None) or policy
    try:
        return dataset_losses(net, cache)
    except (DatasetError, OSError, ValueError, KeyError) as err:   # a cache that does not fit the network
        raise BadInput(f"--data {cache}: {type(err).__name__}: {err}") from None


def executor_text(results: dict) -> str:
    """The report's sentences on the executor's options and the fine stage."""
    from policy.executor import ExecutorConfig
    ex = executor_options(results)
    full = ExecutorConfig(**ex)
    text = ""
    if full.look_again:
        which = "every action's" if full.look_again_actions is None else "each " + ", ".join(full.look_again_actions) + "'s"
        text += (f"On the way to {which} keypoints at least 5 cm away the executor looked again up to {full.look_again} "
                 "time(s) (`ExecutorConfig.look_again`, `look_again_actions`). ")
    if full.grip_in_place:
        text += ("A predicted gripper change happened where the hand was, only the fingers moving "
                 "(`ExecutorConfig.grip_in_place`). ")
    else:
        text += "Gripper changes moved to the predicted pose first (`grip_in_place` off). "
    if full.one_change:
        text += ("After its first keypoint an action changed the gripper at most once; a later predicted change was "
                 "not made (`ExecutorConfig.one_change`). ")
    if full.square_push:
        text += ("An empty fist's level push turned its fingers across the push first, where it was "
                 "(`ExecutorConfig.square_push`). ")
    if full.regrasp:
        text += (f"A grasp gone wrong (the hand stopped short of its descent, or closed on nothing: its own joint "
                 f"state) was undone and the action started over, up to {full.regrasp} time(s) (`ExecutorConfig.regrasp`). ")
    if full.retries and results.get("locator"):
        which = "every action" if full.retry_actions is None else ", ".join(full.retry_actions) or "no action"
        text += (f"When the policy said {which} was done, the grounder `{results['locator']}` judged on the cameras' "
                 "images whether its add effects held; where they did not, it was started over within its keypoint "
                 f"budget, up to {full.retries} time(s) (`ExecutorConfig.retries`, `retry_actions`, `policy.monitor`). ")
    if results.get("locator"):
        refined = results.get("locator_refine")
        text += (f"The action's arguments were located by the grounder `{results['locator']}` (its own positions in "
                 "place of the policy encoder's: anchors and pair geometry, `policy.learned`)")
        if refined:
            text += ", refined from the full-resolution frames (`grounding.refine`)"
            text += "" if refined is True else " for " + ", ".join(refined)
            if results.get("locator_stand"):
                text += (f", an argument of a kind that stands sought where its part rises {results['locator_stand']:g} m "
                         "above the table (`RefineConfig.stand`)")
        text += ". "
    if results.get("fine"):
        text += (f"First keypoints (with a two-step stage, also those after the approach) were refined by the fine "
                 f"stage `{results['fine']}` (`policy.fine`, its card says which actions). ")
    return text

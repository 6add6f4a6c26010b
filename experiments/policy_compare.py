"""Closed-loop evaluations side by side: successes per action of several `policy.evaluate` runs
(the same seeds, say, for two checkpoints or two executor settings), as a Markdown table and a PNG.

    python experiments/policy_compare.py --run before=out/val-old --run after=out/val-new \\
        --out out/compare.md [--png out/compare.png] [--title TEXT]

Each RUN is an output directory of `python -m policy.evaluate` (its results.json). Runs on
different seed bases are refused: a comparison only means something on the same scenes. With
`--first N`, every run counts only its trials 0 to N-1 (read from its trials/ files), so a run of
30 trials an action compares with one of 20 on the same 20 scenes. A RUN may be several outputs
joined by `+` (`--run committed=out/val-a+out/val-b`): one checkpoint's evaluations of different
actions on the same seeds, counted as one run.
"""
from __future__ import annotations

from common.files import read_json

from common.cli import command_parser

from common.report import command_line, fail

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def read_run(path: Path, first: int | None = None) -> dict:
    """One `policy.evaluate` output's results (recounted over its first trials with `first`)."""
    f = Path(path) / "results.json"
    if not f.is_file():
        raise ValueError(f"{f}: no results.json (run python -m policy.evaluate ... --out {path} first)")
    result = read_json(f)
    return result if first is None else first_trials(result, Path(path), first)


def merge(parts: list[dict], where: str) -> dict:
    """One checkpoint's evaluations of different actions on the same seeds as one result: each action
    from the part that tried it, the mean over every action tried."""
    head = parts[0]
    for r in parts[1:]:
        if (r["checkpoint_sha256_16"], r["seed_base"]) != (head["checkpoint_sha256_16"], head["seed_base"]):
            raise ValueError(f"{where}: the parts evaluate other checkpoints or seeds; '+' joins one checkpoint's runs")
    per_action, success = {}, {}
    for r in parts:
        for action, summary in r["per_action"].items():
            if not summary.get("trials"):
                per_action.setdefault(action, summary)
                continue
            if (per_action.get(action) or {}).get("trials"):
                raise ValueError(f"{where}: {action} is in more than one part")
            per_action[action] = summary
            success[action] = r["success"][action]
    mean = sum(success.values()) / len(success) if success else 0.0
    return {**head, "per_action": per_action, "success": success, "mean_success": mean}


def load(runs: list[tuple[str, Path]], first: int | None = None) -> dict[str, dict]:
    out = {}
    for label, path in runs:
        parts = [read_run(Path(p), first) for p in str(path).split("+")]
        out[label] = parts[0] if len(parts) == 1 else merge(parts, str(path))
    bases = {r["seed_base"] for r in out.values()}
    if len(bases) > 1:
        raise ValueError(f"the runs use different seed bases {sorted(bases)}: compare runs on the same scenes")
    return out


def first_trials(result: dict, path: Path, n: int) -> dict:
    """`result` recounted over trials 0 to n-1 of each action (trials/<action>/<i>.json; trials that
    never reached the policy, status other than ok, do not count, as in policy.evaluate)."""
    per_action, success = {}, {}
    for action, summary in result["per_action"].items():
        done = []
        for i in range(n):
            f = path / "trials" / action / f"{i:04d}.json"
            if f.is_file():
                try:
                    done.append(json.loads(f.read_text()))
                except json.JSONDecodeError as err:
                    raise ValueError(f"{f}: not JSON: {err}") from None
        ok = [t for t in done if t.get("status") == "ok"]
        if summary.get("trials") and len(done) < n:
            raise ValueError(f"{path}: {action} has {len(done)} trials, fewer than --first {n}")
        wins = sum(bool(t.get("success")) for t in ok)
        per_action[action] = {**summary, "trials": len(ok), "successes": wins}
        if ok:
            success[action] = wins / len(ok)
    mean = sum(success.values()) / len(success) if success else 0.0
    return {**result, "per_action": per_action, "success": success, "mean_success": mean}


def tried(results: dict[str, dict]) -> list[str]:
    """The actions some run has trials of, in `policy.evaluate`'s order."""
    from policy.evaluate.trials import ACTIONS
    return [a for a in ACTIONS if any((r["per_action"].get(a) or {}).get("trials") for r in results.values())]


def options(result: dict) -> str:
    """A run's executor options and fine stage, as ", refine 1, fine `PATH`" (empty for none)."""
    from policy.evaluate.cli import executor_options
    def text(v):
        if v is None:
            return "all"
        if isinstance(v, (list, tuple)):
            return ",".join(map(str, v))
        return f"{v:g}" if isinstance(v, (int, float)) else str(v)
    parts = [f"{k} {text(v)}" for k, v in sorted(executor_options(result).items())]
    if result.get("fine"):
        parts.append(f"fine `{result['fine']}`")
    if result.get("locator"):
        parts.append(f"locator `{result['locator']}`")
    refined = result.get("locator_refine")
    if refined:
        parts.append("its positions refined for " + ("every action" if refined is True else ",".join(refined))
                     + (f", standing kinds rising {result['locator_stand']:g} m" if result.get("locator_stand") else ""))
    return "".join(f", {p}" for p in parts)


def markdown(results: dict[str, dict], title: str, command: str, note: str = "") -> str:
    labels = list(results)
    actions = tried(results)
    lines = [f"# {title}", ""] + ([note, ""] if note else []) + [f"Regenerate: `{command}`", "",
             "Runs: " + "; ".join(f"{k} = `{r['checkpoint']}` (sha256 {r['checkpoint_sha256_16']}{options(r)})"
                                  for k, r in results.items())
             + f". Seeds {next(iter(results.values()))['seed_base']:,} + trial.", "",
             "| action | " + " | ".join(labels) + " |", "|---|" + "---|" * len(labels)]
    totals = {k: [0, 0] for k in labels}
    for a in actions:
        cells = []
        for k in labels:
            s = results[k]["per_action"].get(a)
            if not s or not s["trials"]:
                cells.append("-")
                continue
            totals[k][0] += s["successes"]
            totals[k][1] += s["trials"]
            cells.append(f"{s['successes']}/{s['trials']}")
        lines.append(f"| {a} | " + " | ".join(cells) + " |")
    lines.append("| **all** | " + " | ".join(f"**{k}/{n}** ({results[l]['mean_success']:.1%} mean)"
                                             for l, (k, n) in totals.items()) + " |")
    return "\n".join(lines) + "\n"


def plot(results: dict[str, dict], path: Path, title: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from common.figures import save_figure
    actions = tried(results)
    fig, ax = plt.subplots(figsize=(max(8.0, 0.45 * len(actions) * len(results) + 2), 4.5))
    width = 0.8 / len(results)
    x = np.arange(len(actions))
    for i, (label, r) in enumerate(results.items()):
        rates = [r["success"].get(a, np.nan) for a in actions]
        ax.bar(x + (i - (len(results) - 1) / 2) * width, rates, width, label=f"{label} ({r['mean_success']:.0%})")
    ax.axhline(0.9, color="k", lw=0.8, ls="--")
    ax.set_xticks(x, actions, rotation=40, ha="right")
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("closed-loop success")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8, loc="lower left")
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = command_parser(__doc__, epilog=1)
    ap.add_argument("--run", action="append", required=True, metavar="LABEL=DIR", help="a policy.evaluate output (several joined by +: one checkpoint's runs of other actions)")
    ap.add_argument("--out", required=True, help="the Markdown table")
    ap.add_argument("--png", help="also a bar chart here")
    ap.add_argument("--title", default="Closed-loop success, side by side")
    ap.add_argument("--note", default="", help="a paragraph under the title (how the runs were made)")
    ap.add_argument("--first", type=int, default=None, metavar="N", help="count only each action's trials 0 to N-1")
    args = ap.parse_args(argv)
    from common.files import atomic_write_text
    try:
        runs = []
        for item in args.run:
            label, sep, path = item.partition("=")
            if not sep or not label or not path:
                raise ValueError(f"--run {item!r}: LABEL=DIR")
            runs.append((label, Path(path)))
        results = load(runs, args.first)
    except ValueError as err:
        return fail(err)
    command = command_line(__file__, argv)
    text = markdown(results, args.title, command, args.note)
    atomic_write_text(Path(args.out), text)
    if args.png:
        plot(results, Path(args.png), args.title)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())

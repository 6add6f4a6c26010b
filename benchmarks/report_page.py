"""How fast a large run's page opens in headless Chromium: a 1,000-episode benchmark folder is made
from a small real run's files (its episode files, logs, storyboards and recordings, copied under
other tasks, seeds and modes: the real schema, not made-up rows), its page is built
(`integration.report.page`), and Chromium opens it `--repeats` times: the time from navigation
start to the table drawn (the page's `tampil-ready` mark), median and worst, and the time to open a
failed episode's detail (its script loaded, its storyboard shown).

    python benchmarks/report_page.py [--episodes 1000] [--repeats 5] [--source RUN] [--out FILE.md]

Without `--source`, the small real run is made first (pick_and_lift, oracle + expert, two episodes
and a disturbed one that fails, `--logs`, its failure recorded; about 20 s).
"""
from __future__ import annotations

import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from common.cli import command_parser   # noqa: E402
from common.report import command_line, fail, publish   # noqa: E402


def small_run(out: Path) -> Path:
    from integration import benchmark
    common = ["--tasks", "pick_and_lift", "--grounding", "oracle", "--policy", "expert", "--workers", "1", "--logs",
              "--out", str(out)]
    assert benchmark.main(common + ["--episodes", "2"]) == 0
    assert benchmark.main(common + ["--episodes", "1", "--disturb", "after=1", "--replans", "0"]) == 0
    return out


def synthesise(source: Path, out: Path, episodes: int) -> Path:
    """OUT with `episodes` episode files made from SOURCE's (each with its template's log, storyboard and
    recording, hard-linked), spread over the eleven tasks and two modes, one in ten a failure."""
    import json

    from common.seeds import CHAIN_VALIDATION
    from integration.benchmark import load_episodes
    from integration.report import log_dir, recording_path
    from sim.tasks import task_names
    found = [(m, t, ep) for m, tasks in load_episodes(source).items() for t, eps in tasks.items() for ep in eps]
    good = next(x for x in found if x[2]["success"])
    bad = next(x for x in found if not x[2]["success"])
    tasks, modes = task_names(), ["oracle+expert_replans3", "oracle+expert_replans0_disturb1"]
    per = -(-episodes // (len(tasks) * len(modes)))
    n = 0
    for mode in modes:
        for task in tasks:
            for i in range(per):
                if n == episodes:
                    break
                m0, t0, template = bad if n % 10 == 9 else good
                ep = {**template, "task": task, "seed": CHAIN_VALIDATION + i, "mode": mode}
                path = out / "episodes" / mode / task / f"{ep['seed']}.json"
                path.parent.mkdir(parents=True, exist_ok=True)
                path.write_text(json.dumps(ep))
                src, dst = log_dir(source, m0, t0, template["seed"]), log_dir(out, mode, task, ep["seed"])
                dst.mkdir(parents=True, exist_ok=True)
                for name in ("log.jsonl", "storyboard.png"):
                    (dst / name).hardlink_to(src / name)
                rec = recording_path(source, m0, t0, template["seed"])
                if not template["success"] and rec.is_file():
                    target = recording_path(out, mode, task, ep["seed"])
                    target.parent.mkdir(parents=True, exist_ok=True)
                    target.hardlink_to(rec)
                n += 1
        shutil.copy(next((source / "episodes").glob("*/command.txt")), out / "episodes" / mode / "command.txt")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = command_parser(__doc__)
    ap.add_argument("--episodes", type=int, default=1000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--source", type=Path, help="a benchmark folder with --logs and a recorded failure "
                                                "(default: made now)")
    ap.add_argument("--out", help="also write the markdown here")
    args = ap.parse_args(argv)
    from common.browser import BrowserMissing, chromium, file_url
    from integration.episode import quiet_drake
    from integration.report import page
    quiet_drake()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        source = args.source or small_run(tmp / "small")      # its page records its failure
        run = synthesise(source, tmp / "large", args.episodes)
        t = time.perf_counter()
        index = page(run)
        build = time.perf_counter() - t
        details = list((run / "page" / "details").glob("*.js"))
        sizes = sum(p.stat().st_size for p in details)
        opened, detail = [], []
        try:
            with chromium(1280, 900) as browser:
                for _ in range(args.repeats):
                    browser.get("about:blank")
                    browser.get(file_url(index))
                    ms = browser.execute_script("return performance.getEntriesByName('tampil-ready')[0].startTime")
                    rows = browser.execute_script("return document.querySelectorAll('#rows tbody tr').length")
                    assert rows == args.episodes, rows
                    opened.append(ms)
                    key = browser.execute_script("return [...document.querySelectorAll('#rows tbody tr.failure')]"
                                                 ".map(t => t.dataset.key)[0]")
                    t = time.perf_counter()
                    browser.execute_script("location.hash = encodeURIComponent(arguments[0])", key)
                    while not browser.execute_script("const i = document.querySelector('#detail img');"
                                                     "return i && i.complete && i.naturalWidth > 0"):
                        time.sleep(0.005)
                    detail.append(1000 * (time.perf_counter() - t))
        except BrowserMissing as err:
            return fail(err)
        import os
        lines = ["# The run page's open time", "", f"`{command_line(__file__, argv)}` on {os.cpu_count()} CPUs "
                 f"(load average {os.getloadavg()[0]:.1f} at the end), Chromium headless.", "",
                 "| episodes | index.html | detail files | page build s | open: navigation to table drawn, median "
                 "(worst) ms | a failure's detail with its storyboard, median ms |", "|---|---|---|---|---|---|",
                 f"| {args.episodes} | {index.stat().st_size / 1024:.0f} KiB | {len(details)}, {sizes / 1024 / len(details):.1f} "
                 f"KiB each | {build:.1f} | {statistics.median(opened):.0f} ({max(opened):.0f}) | "
                 f"{statistics.median(detail):.0f} |", ""]
        return publish("\n".join(lines), args.out)


if __name__ == "__main__":
    sys.exit(main())

"""Screenshots of a run's page by headless Chromium (common.browser), for docs/report.md: the index,
a failed episode's detail, its recording playing, and the page opened from a copy of the run folder
at another path (the copy's address written over the page, since a headless window has no address
bar).

    python benchmarks/report_screenshots.py RUN [--out docs/report] [--episode MODE/TASK/SEED]

RUN is a benchmark's --out with a recorded failure (its page written); the PNGs are reduced to 256
colours to stay small.
"""
from __future__ import annotations

import shutil
import sys
import tempfile
import time
from pathlib import Path
from urllib.parse import quote

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from common.cli import command_parser   # noqa: E402
from common.report import fail   # noqa: E402


def save(image, path: Path) -> None:
    from common.files import atomic
    with atomic(path, ".png") as tmp:
        image.quantize(256).save(tmp, format="PNG", optimize=True)
    print(f"wrote {path} ({path.stat().st_size / 1024:.0f} KiB)")


def wait(browser, script: str, seconds: float = 60.0):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if browser.execute_script(script):
            return
        time.sleep(0.1)
    raise RuntimeError(f"not true within {seconds} s: {script}")


def main(argv: list[str] | None = None) -> int:
    ap = command_parser(__doc__)
    ap.add_argument("run", type=Path)
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parents[1] / "docs" / "report")
    ap.add_argument("--episode", help="the failed episode shown (default: the first recorded failure)")
    ap.add_argument("--seconds", type=float, default=4.0, help="into the recording's playback (default 4)")
    args = ap.parse_args(argv)
    from common.browser import BrowserMissing, chromium, file_url, screenshot
    from integration.report import recording_path
    index = args.run / "index.html"
    if not index.is_file():
        return fail(f"{index}: no page (python -m integration.report {args.run})")
    key = args.episode
    if key is None:
        found = sorted(p for p in (args.run / "recordings").glob("*/*/*.html")
                       if '"success": false' in p.with_suffix(".json").read_text())
        if not found:
            return fail(f"{args.run}: no recorded failure")
        key = "/".join(found[0].relative_to(args.run / "recordings").with_suffix("").parts)
    mode, task, seed = key.split("/")
    try:
        with chromium(1280, 1000) as browser:
            browser.get(file_url(index))
            wait(browser, "return document.body.dataset.ready === '1'")
            save(screenshot(browser), args.out / "index.png")
            browser.get(file_url(index, quote(key, safe="")))
            wait(browser, "const i = document.querySelector('#detail img'); return i && i.complete && i.naturalWidth > 0")
            browser.execute_script(      # the detail from its plans on: plans, actions, events, belief, inspections
                "const p = document.getElementById('detail'); const h = [...p.querySelectorAll('h3')]"
                ".find(h => h.textContent === 'Plans'); if (h) p.scrollTop = h.offsetTop - 8;")
            time.sleep(1.0)
            save(screenshot(browser), args.out / "failure.png")
            browser.set_window_size(960, 620)
            browser.get(file_url(recording_path(args.run, mode, task, seed)))
            wait(browser, "return document.querySelector('canvas') !== null")
            time.sleep(args.seconds)
            save(screenshot(browser), args.out / "recording.png")
            browser.set_window_size(1280, 1000)
            with tempfile.TemporaryDirectory(prefix="elsewhere-") as tmp:
                copy = Path(tmp) / "a copy of" / args.run.resolve().name
                shutil.copytree(args.run, copy)
                browser.get(file_url(copy / "index.html", quote(key, safe="")))
                wait(browser, "const i = document.querySelector('#detail img'); return i && i.complete && i.naturalWidth > 0")
                browser.execute_script(      # its storyboard and recording, loaded from the copy
                    "const p = document.getElementById('detail'); const h = [...p.querySelectorAll('h3')]"
                    ".find(h => h.textContent.startsWith('Storyboard')); if (h) p.scrollTop = h.offsetTop - 8;")
                browser.execute_script(
                    "const b = document.createElement('div'); b.textContent = 'opened from ' + decodeURI(location.href);"
                    "b.style.cssText = 'position:fixed;left:0;right:0;bottom:0;background:#ffd;padding:6px;"
                    "font:13px monospace;z-index:9;border-top:1px solid #aa8'; document.body.appendChild(b);")
                time.sleep(1.0)
                save(screenshot(browser), args.out / "copy.png")
    except BrowserMissing as err:
        return fail(err)
    return 0


if __name__ == "__main__":
    sys.exit(main())

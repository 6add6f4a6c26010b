"""common.page without a browser: the embedded rows, escaping, relative links, a copy of the folder,
detail files that follow the rows, and the runs file."""
from __future__ import annotations

import json
import re
import shutil
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import unquote

import pytest

from common.page import Chart, Column, Page, Table, add_run, checkpoint_entry, href, read_runs, write_page

EVIL = "</script><script>alert(1)</script>"


class Links(HTMLParser):
    def __init__(self):
        super().__init__()
        self.links, self.scripts = [], 0

    def handle_starttag(self, tag, attrs):
        self.links += [v for k, v in attrs if k in ("href", "src") and v]
        self.scripts += tag == "script"


def data(folder: Path) -> dict:
    found = re.search(r'<script id="data" type="application/json">(.*?)</script>', (folder / "index.html").read_text(),
                      re.S)
    return json.loads(found.group(1))


def detail(folder: Path, row: dict) -> list:
    text = (folder / unquote(row["detail"])).read_text()
    return json.loads(re.fullmatch(r"tampilDetail\((.*?), (.*)\);\n", text, re.S).group(2))


def make(folder: Path, n: int = 30) -> Path:
    (folder / "logs").mkdir(parents=True, exist_ok=True)
    (folder / "logs" / "story board.png").write_bytes(b"\x89PNG")
    rows = [{"key": f"mode+x/task/{i}", "task": "task" if i % 3 else EVIL, "seed": i,
             "outcome": ("success", "failure", "error")[i % 3], "seconds": i / 7} for i in range(n)]
    details = {r["key"]: [{"title": "t", "kind": "image", "src": href("logs/story board.png")},
                          {"title": "crash", "kind": "pre", "text": EVIL},
                          {"title": "files", "kind": "links", "items": [["results", "results.md"]]}] for r in rows}
    page = Page(EVIL, [{"command": EVIL, "code": EVIL}], [{"path": "x.safetensors", "sha256": "ab" * 32, "note": EVIL}],
                [Table("t", ["a", EVIL], [["1", EVIL]], folded=True)],
                [Chart("bars", "bars", ["a", EVIL], {"m": [[0.5, 0.2, 0.8], None]}),
                 Chart("k", "lines", ["1", "2"], {EVIL: [1.0, 0.5]}), Chart("causes", "counts", [EVIL], {"m": [3]})],
                [Column("task", "task"), Column("seed", "seed", True), Column("outcome", "outcome")], rows,
                [("results", "results.md")])
    (folder / "results.md").write_text("r")
    write_page(folder, page, details)
    return folder


def test_one_row_per_episode_and_nothing_from_data_is_markup(tmp_path):
    folder = make(tmp_path / "run")
    rows = data(folder)["rows"]
    assert [r["seed"] for r in rows] == list(range(30)) and all(r["detail"] for r in rows)
    text = (folder / "index.html").read_text()
    assert "<script>alert(1)" not in text and "&lt;/script&gt;&lt;script&gt;alert(1)" in text
    parser = Links()
    parser.feed(text)
    assert parser.scripts == 2            # the data and the page's code: none from data
    assert detail(folder, rows[0])[1]["text"] == EVIL       # kept as text, for textContent


def test_every_link_is_relative_and_a_copy_elsewhere_has_every_target(tmp_path):
    folder = make(tmp_path / "run")
    copy = tmp_path / "somewhere" / "else"
    shutil.copytree(folder, copy)
    shutil.rmtree(folder)
    parser = Links()
    parser.feed((copy / "index.html").read_text())
    rows = data(copy)["rows"]
    links = parser.links + [r["detail"] for r in rows]
    links += [s["src"] for r in rows for s in detail(copy, r) if "src" in s]
    links += [h for r in rows for s in detail(copy, r) if s["kind"] == "links" for _, h in s["items"]]
    assert len(links) > 60
    for link in links:
        assert not re.match(r"^[a-z][a-z0-9+.-]*:|^/", link), link
        assert (copy / unquote(link)).exists(), link
    assert str(tmp_path) not in (copy / "index.html").read_text()


def test_detail_files_follow_the_rows(tmp_path):
    folder = make(tmp_path / "run", n=5)
    assert len(list((folder / "page" / "details").glob("*.js"))) == 5
    write_page(folder, Page("t", rows=[{"key": "only", "outcome": "success"}]), {"only": []})
    assert [p.name for p in (folder / "page" / "details").glob("*.js")] == ["only.js"]
    # keys that read the same as file names stay apart
    write_page(folder, Page("t", rows=[{"key": "a/b"}, {"key": "a~b"}]), {"a/b": [], "a~b": []})
    assert len({r["detail"] for r in data(folder)["rows"]}) == 2


def test_links_stay_inside_the_folder():
    assert href(Path("recordings", "oracle+expert", "t", "1.html")) == "recordings/oracle%2Bexpert/t/1.html"
    for bad in ("/tmp/x.png", "../x.png"):
        with pytest.raises(ValueError, match="inside its folder"):
            href(bad)


def test_runs_file_keeps_one_line_per_distinct_run(tmp_path):
    path = tmp_path / "runs.jsonl"
    add_run(path, {"command": "a", "code": "v1", "machine": "m", "time": "1"})
    add_run(path, {"command": "a", "code": "v1", "machine": "m", "time": "2"})
    add_run(path, {"command": "a", "code": "v2", "machine": "m", "time": "3"})
    path.write_text(path.read_text() + '{"torn')
    assert [r["time"] for r in read_runs(path)] == ["2", "3"]


def test_a_checkpoint_entry_takes_the_sha256_of_its_card(tmp_path):
    from common.checkpoints import sha256_file
    weights = tmp_path / "w.safetensors"
    weights.write_bytes(b"weights")
    assert checkpoint_entry(weights) == {"path": str(weights), "sha256": sha256_file(weights),
                                         "note": "no card: the file's own"}
    (tmp_path / "w.json").write_text(json.dumps({"sha256": "cd" * 32}))
    assert checkpoint_entry(weights)["sha256"] == "cd" * 32
    assert checkpoint_entry(tmp_path / "gone.safetensors")["note"] == "missing"

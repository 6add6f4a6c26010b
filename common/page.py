"""One static page of a run: OUT/index.html, self-contained (inline CSS, JS and SVG; no server, no
network), with a detail file per row loaded on demand.

    page = Page(title="...", runs=[{"command": ..., "code": ...}], checkpoints=[...], tables=[Table(...)],
                charts=[Chart(...)], columns=[Column("task", "task"), ...], rows=[{"key": ..., ...}])
    write_page(out, page, details={key: [section, ...]})

The page holds what is small: the run's provenance, summary tables, charts drawn as SVG from their
data, and one row per episode (sortable by any column, filtered by text and outcome). What is large
stays out of it: each row's detail is OUT/page/details/<name>.js, a script that calls
`tampilDetail(key, sections)` and that the page adds as a `<script src>` tag when the row is opened
(a browser refuses fetch and XHR between `file://` pages, never a script tag); images, logs and
Meshcat recordings are referenced by relative links, and a recording's iframe is made only when its
detail opens. Every link is relative to OUT, so a copy of the folder anywhere opens the same page.

A detail is a list of sections, each a dict with "title" and "kind":
  fields (items: [[label, value], ...]), pre (text), image (src, alt), table (headers, rows; a cell
  is text or {"text", "cls"}), list (items), links (items: [[label, href], ...]), recording (src).
Row and cell text is set through the DOM's textContent and the server-rendered parts are
HTML-escaped: nothing from data is ever read as markup.
"""
from __future__ import annotations

import html
import json
import os
import platform
import re
import shutil
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import quote

from common.files import atomic_write_text

ROOT = Path(__file__).resolve().parents[1]
DETAILS = Path("page", "details")
OUTCOMES = ("success", "failure", "error")


@dataclass(frozen=True)
class Column:
    key: str
    label: str
    numeric: bool = False


@dataclass(frozen=True)
class Table:
    """A summary table (rendered into the page as HTML)."""

    title: str
    headers: list[str]
    rows: list[list[str]]
    note: str = ""
    folded: bool = False          # shown folded (a <details> element), opened by a click


@dataclass(frozen=True)
class Chart:
    """A chart drawn as inline SVG from its data.

    bars: `labels` on x, `series` name -> [[value, lo, hi] or None per label] (values in [0, ymax]);
    lines: `labels` the x values, `series` name -> [y per label];
    counts: `labels` the categories, `series` name -> [count per label] (horizontal stacked bars)."""

    title: str
    kind: str
    labels: list[str]
    series: dict[str, list]
    ylabel: str = ""
    ymax: float = 1.0


@dataclass
class Page:
    title: str
    runs: list[dict] = field(default_factory=list)                  # what made it: "command", "code", "machine", "time"
    checkpoints: list[dict] = field(default_factory=list)           # {"path", "sha256", "note"}
    tables: list[Table] = field(default_factory=list)
    charts: list[Chart] = field(default_factory=list)
    columns: list[Column] = field(default_factory=list)
    rows: list[dict] = field(default_factory=list)                  # "key", "outcome" and one value per column
    links: list[tuple[str, str]] = field(default_factory=list)      # (label, relative href): the run's other files
    note: str = ""
    outcomes: tuple[str, ...] = OUTCOMES                            # the rows' "outcome" values (the filter's choices)
    rows_title: str = "Episodes"


# --- provenance ------------------------------------------------------------------------------------
def code_version(root: Path = ROOT) -> str:
    """`git describe --always --dirty` of the code (the commit's sha when there is no tag), else "unknown"."""
    try:
        out = subprocess.run(["git", "-C", str(root), "describe", "--always", "--dirty", "--abbrev=12"],
                             capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return out.stdout.strip() if out.returncode == 0 and out.stdout.strip() else "unknown"


def machine() -> str:
    """This machine in one line: CPUs, platform, Python and GPUs (nvidia-smi's names; "none")."""
    gpus = "none"
    if shutil.which("nvidia-smi"):
        try:
            out = subprocess.run(["nvidia-smi", "--query-gpu=name", "--format=csv,noheader"], capture_output=True,
                                 text=True, timeout=10)
            names = [n.strip() for n in out.stdout.splitlines() if n.strip()]
            gpus = ", ".join(names) or gpus
        except (OSError, subprocess.SubprocessError):
            pass
    return (f"{os.cpu_count()} CPUs, {platform.platform()}, {platform.machine()}, Python "
            f"{platform.python_version()}, GPU: {gpus}")


def checkpoint_entry(path: str | Path) -> dict:
    """{"path", "sha256", "note"} of a file a run used: the sha256 its card records (common.checkpoints),
    else the file's own."""
    from common.checkpoints import CheckpointError, read_card, sha256_file
    path = Path(path)
    shown = str(path.resolve().relative_to(ROOT)) if path.resolve().is_relative_to(ROOT) else str(path)
    try:
        card = read_card(path) or {}
    except CheckpointError:
        card = {}
    if card.get("sha256"):
        return {"path": shown, "sha256": card["sha256"], "note": "from its card"}
    if path.is_file():
        return {"path": shown, "sha256": sha256_file(path), "note": "no card: the file's own"}
    return {"path": shown, "sha256": "", "note": "missing"}


def run_record(command: str, checkpoints=()) -> dict:
    """What made a run: its command, code version, machine, checkpoints (with sha256) and when."""
    return {"command": command, "code": code_version(), "machine": machine(),
            "checkpoints": [checkpoint_entry(p) for p in checkpoints],
            "time": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime())}


def add_run(path: str | Path, record: dict) -> list[dict]:
    """Add `record` to the JSON-lines file of a folder's runs (atomically; a run of the same command,
    code and machine replaces its earlier line); returns every run."""
    runs = read_runs(path)
    same = ("command", "code", "machine")
    runs = [r for r in runs if any(r.get(k) != record.get(k) for k in same)] + [record]
    atomic_write_text(path, "".join(json.dumps(r) + "\n" for r in runs))
    return runs


def read_runs(path: str | Path) -> list[dict]:
    path = Path(path)
    if not path.is_file():
        return []
    runs = []
    for line in path.read_text().splitlines():
        try:
            runs.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return runs


def provenance(runs: list[dict]) -> tuple[list[dict], list[dict]]:
    """(runs, checkpoints) of a page from the records of the runs that made a folder (checkpoints once each)."""
    seen, checkpoints = set(), []
    for r in runs:
        for c in r.get("checkpoints", []):
            if (c.get("path"), c.get("sha256")) not in seen:
                seen.add((c.get("path"), c.get("sha256")))
                checkpoints.append(c)
    return runs, checkpoints


# --- links -----------------------------------------------------------------------------------------
def href(relative: str | Path) -> str:
    """A relative URL of a path inside OUT (each part percent-encoded)."""
    relative = Path(relative)
    if relative.is_absolute() or ".." in relative.parts:
        raise ValueError(f"{relative}: the page links inside its folder only")
    return "/".join(quote(p) for p in relative.parts)


def detail_name(key: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.+-]", "~", key)


# --- writing ---------------------------------------------------------------------------------------
def write_page(out: str | Path, page: Page, details: dict[str, list[dict]] | None = None) -> Path:
    """Write OUT/index.html and OUT/page/details/<name>.js for each row key in `details` (atomically,
    each file; detail files of rows no longer present are removed). Returns the index's path."""
    out = Path(out)
    details = details or {}
    names: dict[str, str] = {}
    for key in details:
        name, n = detail_name(key), 1
        while name in names.values():
            n += 1
            name = f"{detail_name(key)}~{n}"
        names[key] = name
    folder = out / DETAILS
    for key, sections in details.items():
        script = f"tampilDetail({_js(key)}, {_js(sections)});\n"
        atomic_write_text(folder / f"{names[key]}.js", script)
    keep = {f"{n}.js" for n in names.values()}
    if folder.is_dir():
        for stale in folder.glob("*.js"):
            if stale.name not in keep:
                stale.unlink()
    rows = [{**r, "detail": href(DETAILS / f"{names[r['key']]}.js")} if r["key"] in names else r for r in page.rows]
    path = out / "index.html"
    atomic_write_text(path, render(page, rows))
    return path


def _js(value) -> str:
    """`value` as a JavaScript literal safe inside any script (JSON with <, > and & escaped)."""
    return (json.dumps(value, default=str, ensure_ascii=False).replace("&", "\\u0026").replace("<", "\\u003c")
            .replace(">", "\\u003e").replace("\u2028", "\\u2028").replace("\u2029", "\\u2029"))


def e(text) -> str:
    return html.escape(str(text), quote=True)


def render(page: Page, rows: list[dict]) -> str:
    """The index page's HTML."""
    run = "<tr><th>command</th><th>code</th><th>machine</th><th>at</th></tr>" + "".join(
        f"<tr><td><code>{e(r.get('command', 'unknown'))}</code></td><td><code>{e(r.get('code', 'unknown'))}</code></td>"
        f"<td>{e(r.get('machine', 'unknown'))}</td><td>{e(r.get('time', ''))}</td></tr>" for r in page.runs)
    ckpt = ""
    if page.checkpoints:
        ckpt = ("<h3>Checkpoints</h3><table class='small'><tr><th>file</th><th>sha256</th><th></th></tr>"
                + "".join(f"<tr><td><code>{e(c['path'])}</code></td><td><code>{e(c['sha256'])}</code></td>"
                          f"<td>{e(c.get('note', ''))}</td></tr>" for c in page.checkpoints) + "</table>")
    tables = "".join(_table(t) for t in page.tables)
    charts = "".join(f"<figure class='chart'>{_chart(c)}<figcaption>{e(c.title)}</figcaption></figure>"
                     for c in page.charts)
    links = " · ".join(f"<a href='{e(h)}'>{e(label)}</a>" for label, h in page.links)
    data = {"columns": [{"key": c.key, "label": c.label, "numeric": c.numeric} for c in page.columns],
            "rows": rows}
    note = f"<p class='note'>{e(page.note)}</p>" if page.note else ""
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{e(page.title)}</title>
<meta name="viewport" content="width=device-width, initial-scale=1">
<style>{CSS}</style></head>
<body>
<header><h1>{e(page.title)}</h1>{note}<table class="run small">{run}</table>{ckpt}
<p class="small">{links}</p></header>
<section id="summary">{tables}<div class="charts">{charts}</div></section>
<section id="episodes"><h2>{e(page.rows_title)}</h2>
<div class="controls"><input id="filter" type="search" placeholder="filter: any text (task, cause, seed...)">
<select id="outcome"><option value="">every outcome</option>{''.join(f'<option>{e(o)}</option>' for o in page.outcomes)}</select>
<span id="shown"></span></div>
<table id="rows"><thead></thead><tbody></tbody></table></section>
<aside id="detail" hidden><button id="close" title="close (Esc)">×</button><div id="detail-body"></div></aside>
<script id="data" type="application/json">{_js(data)}</script>
<script>{JS}</script>
</body></html>
"""


def _table(t: Table) -> str:
    head = "".join(f"<th>{e(h)}</th>" for h in t.headers)
    body = "".join("<tr>" + "".join(f"<td>{e(c)}</td>" for c in row) + "</tr>" for row in t.rows)
    note = f"<p class='note'>{e(t.note)}</p>" if t.note else ""
    if t.folded:
        return (f"<details><summary>{e(t.title)}</summary><table class='summary small'><tr>{head}</tr>{body}</table>"
                f"{note}</details>")
    return f"<h2>{e(t.title)}</h2><table class='summary'><tr>{head}</tr>{body}</table>{note}"


PALETTE = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22",
           "#17becf")


def _legend(names, x0: float, y: float) -> str:
    return "".join(f"<rect x='{x0}' y='{y + 14 * i - 8}' width='10' height='10' fill='{PALETTE[i % len(PALETTE)]}'/>"
                   f"<text x='{x0 + 14}' y='{y + 14 * i + 1}'>{e(n)}</text>" for i, n in enumerate(names))


def _chart(c: Chart) -> str:
    return {"bars": _bars, "lines": _lines, "counts": _counts}[c.kind](c)


def _bars(c: Chart) -> str:
    names = list(c.series)
    n = max(1, len(c.labels))
    w, h, left, bottom, top = max(240, 30 * n * max(1, len(names)) ** 0.6 + 80), 220, 44, 80, 12
    legend_w = 12 + 7 * max((len(s) for s in names), default=0)
    plot_w = w - left - 10
    group = plot_w / n
    bar = group * 0.8 / max(1, len(names))
    y = lambda v: top + (h - top - bottom) * (1 - min(max(v / c.ymax, 0), 1))     # noqa: E731
    parts = [f"<line x1='{left}' y1='{y(c.ymax * t)}' x2='{left + plot_w}' y2='{y(c.ymax * t)}' class='grid'/>"
             f"<text x='{left - 4}' y='{y(c.ymax * t) + 4}' text-anchor='end'>{c.ymax * t:g}</text>"
             for t in (0, 0.25, 0.5, 0.75, 1)]
    for j, label in enumerate(c.labels):
        cx = left + group * (j + 0.5)
        parts.append(f"<text transform='translate({cx + 3},{h - bottom + 8}) rotate(50)'>{e(label)}</text>")
        for i, name in enumerate(names):
            v = c.series[name][j]
            if v is None:
                continue
            x = left + group * j + group * 0.1 + bar * i
            value, lo, hi = (list(v) + [None, None])[:3]
            parts.append(f"<rect x='{x:.1f}' y='{y(value):.1f}' width='{bar:.1f}' height='{y(0) - y(value):.1f}' "
                         f"fill='{PALETTE[i % len(PALETTE)]}'><title>{e(name)} {e(label)}: {value:.3g}"
                         + (f" [{lo:.2f}, {hi:.2f}]" if lo is not None else "") + "</title></rect>")
            if lo is not None:
                xm = x + bar / 2
                parts.append(f"<line x1='{xm:.1f}' y1='{y(lo):.1f}' x2='{xm:.1f}' y2='{y(hi):.1f}' class='err'/>")
    parts.append(f"<text x='12' y='{top + (h - top - bottom) / 2}' transform='rotate(-90 12 {top + (h - top - bottom) / 2})' "
                 f"text-anchor='middle'>{e(c.ylabel)}</text>")
    parts.append(_legend(names, w + 6, top + 8))
    return f"<svg width='{w + legend_w + 10:.0f}' height='{h}' class='plot'>{''.join(parts)}</svg>"


def _lines(c: Chart) -> str:
    names = list(c.series)
    w, h, left, bottom, top = 300, 200, 44, 36, 12
    legend_w = 12 + 7 * max((len(s) for s in names), default=0)
    n = max(len(c.labels), 2)
    x = lambda i: left + (w - left - 10) * i / (n - 1)     # noqa: E731
    y = lambda v: top + (h - top - bottom) * (1 - min(max(v / c.ymax, 0), 1))     # noqa: E731
    parts = [f"<line x1='{left}' y1='{y(c.ymax * t)}' x2='{w - 10}' y2='{y(c.ymax * t)}' class='grid'/>"
             f"<text x='{left - 4}' y='{y(c.ymax * t) + 4}' text-anchor='end'>{c.ymax * t:g}</text>"
             for t in (0, 0.25, 0.5, 0.75, 1)]
    parts += [f"<text x='{x(i)}' y='{h - bottom + 14}' text-anchor='middle'>{e(label)}</text>"
              for i, label in enumerate(c.labels)]
    for k, name in enumerate(names):
        pts = " ".join(f"{x(i):.1f},{y(v):.1f}" for i, v in enumerate(c.series[name]) if v is not None)
        colour = PALETTE[k % len(PALETTE)]
        parts.append(f"<polyline points='{pts}' fill='none' stroke='{colour}' stroke-width='2'><title>{e(name)}</title></polyline>")
        parts += [f"<circle cx='{x(i):.1f}' cy='{y(v):.1f}' r='3' fill='{colour}'><title>{e(name)} k={e(c.labels[i])}: "
                  f"{v:.2f}</title></circle>" for i, v in enumerate(c.series[name]) if v is not None]
    parts.append(f"<text x='{(left + w) / 2}' y='{h - 4}' text-anchor='middle'>{e(c.ylabel)}</text>")
    parts.append(_legend(names, w + 6, top + 8))
    return f"<svg width='{w + legend_w + 10:.0f}' height='{h}' class='plot'>{''.join(parts)}</svg>"


def _counts(c: Chart) -> str:
    names = list(c.series)
    label_w = 12 + 7 * max((len(s) for s in c.labels), default=4)
    w, row = 300, 22
    h = 20 + row * max(1, len(c.labels)) + 14 * len(names)
    total = [sum(c.series[n][j] for n in names) for j in range(len(c.labels))]
    scale = (w - 40) / max(max(total, default=1), 1)
    parts = []
    if not c.labels:
        parts.append("<text x='10' y='20'>no failures</text>")
    for j, label in enumerate(c.labels):
        yy, x = 10 + row * j, label_w
        parts.append(f"<text x='{label_w - 6}' y='{yy + 14}' text-anchor='end'>{e(label)}</text>")
        for i, name in enumerate(names):
            v = c.series[name][j]
            if v:
                parts.append(f"<rect x='{x:.1f}' y='{yy + 2}' width='{v * scale:.1f}' height='{row - 6}' "
                             f"fill='{PALETTE[i % len(PALETTE)]}'><title>{e(name)} {e(label)}: {v}</title></rect>")
                x += v * scale
        parts.append(f"<text x='{x + 4:.1f}' y='{yy + 14}'>{total[j]}</text>")
    parts.append(_legend(names, 10, 24 + row * max(1, len(c.labels))))
    return f"<svg width='{label_w + w}' height='{h}' class='plot'>{''.join(parts)}</svg>"


CSS = """
body{font:14px/1.4 system-ui,sans-serif;margin:0 1.2em 2em;color:#222}
h1{font-size:1.35em;margin:.6em 0 .3em}h2{font-size:1.1em;margin:1.1em 0 .4em}h3{font-size:1em;margin:.8em 0 .3em}
table{border-collapse:collapse}td,th{padding:2px 8px;border-bottom:1px solid #e4e4e4;text-align:left;vertical-align:top}
table.small,.small{font-size:12px}.run td:first-child{max-width:60em}.run th{color:#555;font-weight:normal}
code,pre{font:12px/1.35 ui-monospace,monospace}pre{background:#f6f6f6;padding:6px;overflow:auto;max-height:28em}
details{margin:.5em 0}summary{cursor:pointer;font-weight:600}.note{color:#555;font-size:12px;max-width:70em}
.charts{display:flex;flex-wrap:wrap;gap:1.5em}.chart{margin:0}figcaption{font-size:12px;color:#444;text-align:center}
svg.plot text{font-size:10px;fill:#333}svg .grid{stroke:#ddd}svg .err{stroke:#111;stroke-width:1.2}
.controls{margin:.3em 0 .5em;display:flex;gap:.6em;align-items:center}#filter{width:28em;padding:3px}
#rows th{cursor:pointer;user-select:none;background:#f3f3f3;position:sticky;top:0}
#rows th.asc::after{content:" ▲"}#rows th.desc::after{content:" ▼"}
#rows tbody tr{cursor:pointer}#rows tbody tr:hover{background:#eef4ff}
tr.failure td.o{color:#b00;font-weight:600}tr.error td.o{color:#fff;background:#b00}tr.success td.o{color:#070}tr.changed td.o{color:#b00;font-weight:600}
td.bad{color:#b00}td.good{color:#070}
#detail{position:fixed;top:0;right:0;bottom:0;width:min(62em,70vw);overflow:auto;background:#fff;
box-shadow:-4px 0 16px rgba(0,0,0,.25);padding:.4em 1.2em 2em}#close{float:right;font-size:20px;border:0;background:none;cursor:pointer}
#detail img{max-width:100%;border:1px solid #ddd}#detail iframe{width:100%;height:30em;border:1px solid #ccc}
"""

JS = r"""
(function(){
const data = JSON.parse(document.getElementById('data').textContent);
const cols = data.columns, rows = data.rows, byKey = new Map(rows.map(r => [r.key, r]));
const thead = document.querySelector('#rows thead'), tbody = document.querySelector('#rows tbody');
const filter = document.getElementById('filter'), outcome = document.getElementById('outcome');
let sortKey = null, sortDir = 1;
const text = r => cols.map(c => r[c.key] == null ? '' : String(r[c.key])).join(' ').toLowerCase();
rows.forEach(r => { r._text = text(r); });
const htr = document.createElement('tr');
cols.forEach(c => { const th = document.createElement('th'); th.textContent = c.label; th.dataset.key = c.key;
  th.onclick = () => { sortDir = sortKey === c.key ? -sortDir : 1; sortKey = c.key; draw(); }; htr.appendChild(th); });
thead.appendChild(htr);
function draw(){
  const q = filter.value.trim().toLowerCase(), o = outcome.value;
  let shown = rows.filter(r => (!o || r.outcome === o) && (!q || q.split(/\s+/).every(w => r._text.includes(w))));
  if (sortKey){ const c = cols.find(c => c.key === sortKey);
    shown = shown.slice().sort((a, b) => { const x = a[sortKey], y = b[sortKey];
      if (x == null) return 1; if (y == null) return -1;
      return sortDir * (c.numeric ? x - y : String(x).localeCompare(String(y), undefined, {numeric: true})); }); }
  thead.querySelectorAll('th').forEach(th => th.className = th.dataset.key === sortKey ? (sortDir > 0 ? 'asc' : 'desc') : '');
  const frag = document.createDocumentFragment();
  for (const r of shown){ const tr = document.createElement('tr'); tr.className = r.outcome || ''; tr.dataset.key = r.key;
    for (const c of cols){ const td = document.createElement('td'); const v = r[c.key];
      td.textContent = v == null ? '-' : (c.numeric && typeof v === 'number' && !Number.isInteger(v) ? v.toFixed(1) : v);
      if (c.key === 'outcome') td.className = 'o'; tr.appendChild(td); }
    frag.appendChild(tr); }
  tbody.replaceChildren(frag);
  document.getElementById('shown').textContent = shown.length + ' of ' + rows.length + ' shown';
}
filter.oninput = draw; outcome.onchange = draw;
tbody.onclick = ev => { const tr = ev.target.closest('tr'); if (tr) location.hash = encodeURIComponent(tr.dataset.key); };
const panel = document.getElementById('detail'), body = document.getElementById('detail-body'), cache = new Map();
function el(tag, txt, cls){ const n = document.createElement(tag); if (txt != null) n.textContent = txt; if (cls) n.className = cls; return n; }
function cell(v){ const td = el('td'); if (v && typeof v === 'object'){ td.textContent = v.text; if (v.cls) td.className = v.cls; }
  else td.textContent = v == null ? '' : v; return td; }
function section(s){
  const box = el('section'); if (s.title) box.appendChild(el('h3', s.title));
  if (s.kind === 'fields'){ const t = el('table', null, 'small'); for (const [k, v] of s.items){ const tr = el('tr');
      tr.appendChild(el('th', k)); tr.appendChild(cell(v)); t.appendChild(tr); } box.appendChild(t); }
  else if (s.kind === 'pre') box.appendChild(el('pre', s.text, s.cls));
  else if (s.kind === 'image'){ const a = el('a'); a.href = s.src; const img = el('img'); img.src = s.src; img.alt = s.alt || '';
      a.appendChild(img); box.appendChild(a); }
  else if (s.kind === 'table'){ const t = el('table', null, 'small'); const h = el('tr'); s.headers.forEach(x => h.appendChild(el('th', x)));
      t.appendChild(h); for (const r of s.rows){ const tr = el('tr'); r.forEach(v => tr.appendChild(cell(v))); t.appendChild(tr); }
      box.appendChild(t); }
  else if (s.kind === 'list'){ const ul = el('ul'); s.items.forEach(x => ul.appendChild(el('li', x))); box.appendChild(ul); }
  else if (s.kind === 'links'){ const p = el('p'); s.items.forEach(([label, href], i) => { if (i) p.appendChild(document.createTextNode(' · '));
      const a = el('a', label); a.href = href; p.appendChild(a); }); box.appendChild(p); }
  else if (s.kind === 'recording'){ const f = el('iframe'); f.src = s.src; f.title = 'Meshcat recording'; box.appendChild(f);
      const a = el('a', 'open the recording alone'); a.href = s.src; box.appendChild(el('br')); box.appendChild(a); }
  return box;
}
function show(key){
  const r = byKey.get(key); if (!r){ panel.hidden = true; return; }
  panel.hidden = false; body.replaceChildren(el('h2', cols.map(c => r[c.key]).filter(v => v != null).slice(0, 4).join(' · ')));
  if (!r.detail){ body.appendChild(el('p', 'no detail for this row')); return; }
  if (cache.has(key)){ render(key); return; }
  body.appendChild(el('p', 'loading…', 'loading'));
  const s = document.createElement('script'); s.src = r.detail;
  s.onerror = () => { body.appendChild(el('p', 'its detail file ' + r.detail + ' is missing', 'bad')); };
  document.head.appendChild(s);
}
function render(key){ if (decodeURIComponent(location.hash.slice(1)) !== key) return;
  body.querySelectorAll('.loading').forEach(n => n.remove());
  for (const s of cache.get(key)) body.appendChild(section(s));
  panel.dataset.loaded = key; }
window.tampilDetail = (key, sections) => { cache.set(key, sections); render(key); };
function route(){ const key = decodeURIComponent(location.hash.slice(1)); if (key) show(key); else panel.hidden = true; }
document.getElementById('close').onclick = () => { history.replaceState(null, '', location.pathname + location.search); panel.hidden = true; };
document.addEventListener('keydown', ev => { if (ev.key === 'Escape') document.getElementById('close').onclick(); });
window.addEventListener('hashchange', route);
draw(); route();
performance.mark('tampil-ready');
document.body.dataset.ready = '1';
})();
"""

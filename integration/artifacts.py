"""What an episode leaves, as listeners of the loop's events: the terminal printer, the
JSON-lines log and the storyboard PNG (front camera before and after each action)."""
from __future__ import annotations

import json
from pathlib import Path
from typing import TextIO

import numpy as np

from common.figures import save_figure


class EventLog:
    """Appends every event as one JSON line to `path` and flushes it: a killed episode keeps
    everything logged up to the kill."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "w")

    def __call__(self, event: dict) -> None:
        self._f.write(json.dumps(event, default=_plain) + "\n")
        self._f.flush()

    def close(self) -> None:
        self._f.close()


def _plain(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    return str(x)


def read_log(path: str | Path) -> list[dict]:
    """The events of a JSON-lines log (a torn last line from a killed run is skipped)."""
    out = []
    for line in Path(path).read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out


class Printer:
    """Human-readable progress on `stream`: what the grounding changed, each plan, each action
    with its outcome and timing, replans, and one final success or failure line."""

    def __init__(self, stream: TextIO):
        self.out = stream

    def p(self, text: str) -> None:
        print(text, file=self.out, flush=True)

    def __call__(self, e: dict) -> None:
        kind = e["event"]
        if kind == "start":
            self.p(f"task: {e['task']} (seed {e['seed']})   grounding: {e['grounder']}   policy: {e['executor']}"
                   f"   replans: {e['config']['replans']}")
            self.p(f"objects: {', '.join(f'{o} - {t}' for o, t in e['objects'].items())}")
            self.p(f"goal: {' '.join(e['goal'])}")
        elif kind == "grounding":
            if e["added"] is None:
                self.p(f"  ground: {len(e['true'])} atoms hold ({e['seconds'] * 1000:.1f} ms)")
            else:
                spatial = ("(left ", "(right ", "(front ", "(behind ")
                moved = sum(a.startswith(spatial) for a in e["added"] + e["removed"])
                change = " ".join([f"+{a}" for a in e["added"] if not a.startswith(spatial)]
                                  + [f"-{a}" for a in e["removed"] if not a.startswith(spatial)])
                change = (change + (f" and {moved} spatial relations" if moved else "")).strip() or "no change"
                self.p(f"  ground: {change} ({e['seconds'] * 1000:.1f} ms)")
        if kind == "grounding" and e.get("doubtful"):
            shown = sorted(e["doubtful"].items(), key=lambda t: abs(t[1] - 0.5))[:4]
            self.p(f"  belief: {len(e['doubtful'])} doubtful: "
                   + ", ".join(f"{a} {p:.2f}" for a, p in shown) + (" ..." if len(e["doubtful"]) > 4 else ""))
        elif kind == "inspection":
            seen = ", ".join(f"{a} {p:.2f} -> {e['after'][a]:.2f}" for a, p in e["atoms"].items()) if e.get("after") else ""
            self.p(f"  inspect {' '.join(e['objects'])}: {e['what']}" + (f" ({e['seconds']:.1f} s): {seen}" if seen else ""))
        elif kind == "unconfirmed":
            self.p(f"  goal believed, not seen: the reading says {e['reading']}")
        elif kind == "repair":
            self.p(f"  repair: state {e['rank']} ({' '.join(e['flipped'])}) {'has a plan' if e['solved'] else 'has none'}")
        elif kind == "plan":
            if e["plan"] is None:
                self.p(f"  plan: none ({e['status']}) [{e['planner']}, {e['seconds'] * 1000:.1f} ms]")
            else:
                self.p(f"  plan ({len(e['plan'])} actions, {e['planner']}, {e['seconds'] * 1000:.1f} ms): "
                       f"{' '.join(e['plan'])}")
        elif kind == "action":
            self.p(f"{e['step']}. {e['action']}")
        elif kind == "outcome":
            how = "done" if e["completed"] else f"FAILED ({e['cause']}: {e['message']})"
            self.p(f"  {how}: {e['keypoints']} keypoints, {e['seconds']:.1f} s wall, {e['sim_seconds']:.1f} s simulated")
        elif kind == "monitor":
            if not e["effects_hold"]:
                self.p(f"  monitor: effects do not hold (missing {' '.join(e['missing']) or '-'}; "
                       f"still true {' '.join(e['unexpected']) or '-'})")
            elif not e["plan_valid"]:
                self.p("  monitor: the rest of the plan no longer reaches the goal from the observed state")
        elif kind == "disturbance":
            self.p(f"  disturbance: {e['what']}")
        elif kind == "replan":
            self.p(f"  replan {e['count']}/{e['budget']}: {e['reason']}")
        elif kind == "end":
            t = e["seconds"]
            timing = (f"{e['wall_seconds']:.1f} s wall (execute {t['execute']:.1f} s, ground {t['ground'] * 1000:.0f} ms, "
                      f"plan {t['plan'] * 1000:.0f} ms, monitor {t['monitor'] * 1000:.0f} ms), "
                      f"{e['sim_seconds']:.1f} s simulated")
            if e["success"]:
                self.p(f"success: the goal holds after {e['actions']} actions and {e['replans']} replans; {timing}")
            else:
                self.p(f"failure: {e['reason']} ({e['actions']} actions, {e['replans']} replans; {timing})")


class Storyboard:
    """Collects the front camera before and after each action and writes one PNG: one panel per
    action (before | after), the action as its caption, failures and disturbances marked in red,
    and with a belief the atoms it doubts after the action (probability in [0.2, 0.8])."""

    def __init__(self, world, camera: str = "front"):
        self.world = world
        self.camera = camera
        self.panels: list[dict] = []
        self._before: np.ndarray | None = None

    def _frame(self) -> np.ndarray:
        return self.world.observe().cameras[self.camera].rgb.copy()

    def __call__(self, e: dict) -> None:
        kind = e["event"]
        if kind == "action":
            self._before = self._frame()
            self.panels.append({"caption": f"{e['step']}. {e['action']}", "before": self._before, "after": None,
                                "ok": True, "note": ""})
        elif kind == "grounding" and self.panels and e.get("doubtful") is not None:
            shown = sorted(e["doubtful"].items(), key=lambda t: abs(t[1] - 0.5))[:3]
            self.panels[-1]["doubt"] = ", ".join(f"{a} {p:.2f}" for a, p in shown)
        elif kind == "outcome" and self.panels:
            if not e["completed"]:
                self.panels[-1]["note"] = e["cause"] or "failed"
        elif kind == "monitor" and self.panels:
            panel = self.panels[-1]
            if e["action"] is None:     # after a disturbance: the after frame shows it
                panel["after"] = self._frame()
                panel["note"] = (panel["note"] + " + disturbed").strip(" +")
                return
            panel["after"] = self._frame()
            panel["ok"] = bool(e["effects_hold"])
            if not e["effects_hold"]:
                panel["note"] = panel["note"] or "effects missing"

    def save(self, path: str | Path, title: str = "") -> Path | None:
        if not self.panels:
            return None
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        cols = min(4, len(self.panels))
        rows = (len(self.panels) + cols - 1) // cols
        fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 2.2 * rows + 0.4), squeeze=False)
        for ax in axes.flat:
            ax.axis("off")
        for ax, panel in zip(axes.flat, self.panels):
            after = panel["after"] if panel["after"] is not None else np.zeros_like(panel["before"])
            gap = np.full((panel["before"].shape[0], 4, 3), 255, np.uint8)
            ax.imshow(np.concatenate([panel["before"][..., :3], gap, after[..., :3]], axis=1))
            bad = not panel["ok"] or panel["note"]
            caption = panel["caption"] + (f"\n{panel['note']}" if panel["note"] else "")
            if panel.get("doubt"):
                caption += f"\ndoubt: {panel['doubt']}"
            ax.set_title(caption, fontsize=8, color="red" if bad else "black")
            if not panel["ok"]:
                for spine in ax.spines.values():
                    spine.set_visible(True)
                    spine.set_edgecolor("red")
                    spine.set_linewidth(3)
                ax.axis("on")
                ax.set_xticks([])
                ax.set_yticks([])
        if title:   # wrapped to the figure's width (a one-panel figure is narrow)
            import textwrap
            fig.suptitle(textwrap.fill(title + "   (each panel: before | after)", width=int(13 * 3.6 * cols)),
                         fontsize=9)
        fig.tight_layout()
        return save_figure(fig, path)

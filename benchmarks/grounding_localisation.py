"""How precisely a grounder locates objects, and where its left/front errors lie against the dead band.

    python benchmarks/grounding_localisation.py grounding/checkpoints/grounder.safetensors \\
        --data data/cache/demos-val-64-44 [--observations 1500] [--out docs/grounding/localisation.md]

left/right/front/behind compare two centres along one axis with a dead band
(`sim.predicates.PredicateConfig.direction_margin`, 3 cm): a pair whose true difference lies near the
band's edge is decided by a few millimetres, so the located centres' error bounds how many such atoms
(and whole states) a grounder can get right. This scores a sample of the cache's observations once
(`grounding.evaluate.score`, the model alone, no consistency rules) and reports the located centres'
error per world axis, then for left and front: how many atoms are wrong at 0.5, by how far the true
difference lies from the band's edge, and the error of the located pair difference along the axis.
The true poses are read for scoring only. `--frames CACHE_128` (the same episodes at the cameras' own
resolution) adds the error per axis of the centres refined from those frames (`grounding.refine`), and a
table per object kind of the horizontal error located and refined with every kind tried (what
`RefineConfig.skip_types` is chosen by: the types whose refined centres are over 2 cm off in at least
`SKIP_MARGIN` more of their observations than located).
"""
from __future__ import annotations

from common.cli import command_parser

from common.report import command_line, fail, publish

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

BINS = (0.0, 0.005, 0.01, 0.02, 0.05, np.inf)
"""m: the edges of the |true difference - dead band| bins."""
SKIP_MARGIN = 0.05
"""A kind is marked for `RefineConfig.skip_types` where refining puts this much more of it over 2 cm off."""


def localisation(model, cache, index: np.ndarray, frames=None) -> dict:
    """{"axes": {x|y|z: located - true centre errors (m)}, "left"/"front": {"wrong": bool per atom,
    "distance": |true difference - margin| (m), "pair_error": located - true difference along the axis (m)}}
    (the differences past the dead band by `sim.predicates.direction_excess`, the predicates' own);
    with frame cache `frames`, also "refined": {x|y|z: refined - true centre errors (m)} and "types":
    {kind: (located, refined with every kind tried) horizontal errors (m)}."""
    import torch
    from grounding.atoms import predicate_index
    from grounding.evaluate.metrics import score
    from planner import Atom
    from sim.predicates import direction_excess
    with torch.no_grad():
        s = score(model, cache, index=index)
    true = np.asarray(cache.array("poses")[index][:, :, :3, 3], float)
    located = np.asarray(s["located"][index], float)
    valid = ~np.isnan(located[..., 0]) & (np.abs(true).sum(-1) > 0)
    err = (located - true)[valid]
    out: dict = {"axes": {k: err[:, i] for i, k in enumerate("xyz")}}
    if frames is not None:
        from grounding.refine import refine_cached
        from grounding.refine import RefineConfig
        refined = refine_cached(frames, s["located"], cache)[0][index]
        out["refined"] = {k: (refined - true)[valid][:, i] for i, k in enumerate("xyz")}
        every = refine_cached(frames, s["located"], cache, RefineConfig(skip_types=()))[0][index]
        slot_types = np.full(true.shape[:2], "", dtype=object)            # each object slot's PDDL type
        for r, m in enumerate(index):
            types = cache.episodes[cache.episode_of(int(m))]["types"]
            slot_types[r, :len(types)] = types
        slot_types = slot_types[valid]
        horizontal = lambda c: np.linalg.norm((c - true)[valid][:, :2], axis=1)  # noqa: E731
        out["types"] = {k: (horizontal(located)[slot_types == k], horizontal(every)[slot_types == k])
                        for k in sorted(set(slot_types))}
    row_of = {int(m): i for i, m in enumerate(index)}
    excess = [(direction_excess(true[r]), direction_excess(np.nan_to_num(located[r]))) for r in range(len(index))]
    for name in ("left", "front"):
        pid = predicate_index(name)
        wrong, distance, pair = [], [], []
        for k in np.flatnonzero(s["pred"] == pid):
            m = int(s["obs"][k])
            ep = cache.episodes[cache.episode_of(m)]
            a = Atom.parse(ep["atoms"][int(s["atom"][k])])
            i, j = (ep["objects"].index(x) for x in a.args)
            by_truth, by_located = (e[name][i, j] for e in excess[row_of[m]])
            wrong.append(bool((s["p"][k] >= 0.5) != (s["y"][k] > 0.5)))
            distance.append(abs(by_truth))
            pair.append(by_located - by_truth)
        out[name] = {"wrong": np.array(wrong, bool), "distance": np.array(distance), "pair_error": np.array(pair)}
    return out


def markdown(result: dict, title: str, command: str, note: str = "") -> str:
    cm = lambda v: f"{100 * v:.2f}"
    lines = [f"# {title}", ""] + ([note, ""] if note else []) + [f"Regenerate: `{command}`", "",
             "Located centre - true centre, per world axis (cm):", "",
             "| centres | axis | objects | bias | median abs | p90 abs |", "|---|---|---|---|---|---|"]
    for label, key in (("located", "axes"), ("refined (grounding.refine)", "refined")):
        for k, e in result.get(key, {}).items():
            if len(e):
                lines.append(f"| {label} | {k} | {len(e)} | {cm(e.mean())} | {cm(np.median(np.abs(e)))} | "
                             f"{cm(np.percentile(np.abs(e), 90))} |")
    if result.get("types"):
        lines += ["", "Horizontal error per object kind, located and refined with every kind tried (cm; the types that "
                      f"refining puts over 2 cm off in at least {100 * SKIP_MARGIN:g} percentage points more of their "
                      "observations: "
                      f"{', '.join(k for k, (a, b) in result['types'].items() if (b > 0.02).mean() >= (a > 0.02).mean() + SKIP_MARGIN) or 'none'}):",
                  "", "| kind | objects | located median | located > 2 cm | refined median | refined > 2 cm |",
                  "|---|---|---|---|---|---|"]
        for k, (a, b) in result["types"].items():
            lines.append(f"| {k} | {len(a)} | {cm(np.median(a))} | {100 * (a > 0.02).mean():.1f}% | {cm(np.median(b))} | "
                         f"{100 * (b > 0.02).mean():.1f}% |")
    for name in ("left", "front"):
        r = result[name]
        n, bad = len(r["wrong"]), int(r["wrong"].sum())
        pe = np.abs(r["pair_error"])
        lines += ["", f"{name}: {n} atoms, {bad} wrong at 0.5 ({100 * bad / max(n, 1):.1f}%); the located pair "
                      f"difference along the axis off by {cm(np.median(pe)) if n else '-'} cm median, "
                      f"{cm(np.percentile(pe, 90)) if n else '-'} cm p90.", "",
                  "| true difference from the band's edge (cm) | atoms | wrong | wrong share |", "|---|---|---|---|"]
        for lo, hi in zip(BINS[:-1], BINS[1:]):
            sel = (r["distance"] >= lo) & (r["distance"] < hi)
            k = int(sel.sum())
            w = int(r["wrong"][sel].sum())
            span = f"{100 * lo:g}-{100 * hi:g}" if np.isfinite(hi) else f"{100 * lo:g}+"
            lines.append(f"| {span} | {k} | {w} | {f'{100 * w / k:.1f}%' if k else '-'} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = command_parser(__doc__, epilog=2)
    ap.add_argument("checkpoint", help="a grounding checkpoint that locates objects (PerTAMP or OOTAMP with locate)")
    ap.add_argument("--data", required=True, help="a frame cache (python -m grounding.train.cache)")
    ap.add_argument("--frames", help="the same episodes' frame cache at full resolution: also the refined centres' errors")
    ap.add_argument("--observations", type=int, default=1500, help="observations sampled from the cache")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", help="also write the Markdown here")
    ap.add_argument("--title", default="Grounding: localisation and the dead band")
    ap.add_argument("--note", default="")
    args = ap.parse_args(argv)
    import torch
    from grounding.train.cache import FrameCache
    from grounding.models import load_checkpoint
    from common.checkpoints import CheckpointError
    from sim.dataset import DatasetError
    if args.observations < 1:
        print("error: --observations: at least 1", file=sys.stderr)
        return 2
    torch.set_num_threads(args.threads)
    try:
        model, _ = load_checkpoint(args.checkpoint)
        cache = FrameCache(args.data)
        frames = FrameCache(args.frames) if args.frames else None
    except (DatasetError, CheckpointError, OSError) as err:
        return fail(err)
    rng = np.random.default_rng(args.seed)
    index = np.sort(rng.choice(len(cache), min(len(cache), args.observations), replace=False))
    try:
        result = localisation(model, cache, index, frames)
    except ValueError as err:
        return fail(err)
    if not len(result["axes"]["x"]):
        print(f"error: {args.checkpoint}: the model locates no object (no `locate` output)", file=sys.stderr)
        return 2
    command = command_line(__file__, argv)
    text = markdown(result, args.title, command, args.note)
    return publish(text, args.out)


if __name__ == "__main__":
    sys.exit(main())

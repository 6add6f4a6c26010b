"""python -m grounding.evaluate: how well a grounder grounds, per predicate, beside the thesis.

    python -m grounding.evaluate runs/ootamp/best.safetensors --data data/cache/test-64 --out out/eval \\
        [--json out/eval/metrics.json] [--calibrate-held-out data/cache/train-64 | --calibrate VAL_CACHE] \
        [--consistency default --frames data/cache/test-128]

Over every observation of the cache (the natural distribution): per predicate the base rate,
accuracy, precision, recall and F1; totals TP/TN/FP/FN (as the thesis's table 5.6); the share of
observations whose whole state is exactly right; the expected calibration error (15 bins) with a
reliability diagram; a per-predicate F1 bar chart; a page of the worst false positives and
negatives with the front camera's image. `--calibrate-held-out TRAIN` first fits one
temperature and bias per predicate (Platt scaling, least negative log-likelihood) on the training episodes
that training held out for validation (`--calibrate VAL`: on a whole validation cache) and
writes the calibrated checkpoint beside the output. `--consistency default --frames CACHE128` scores
what the learned grounder answers live: the domain's rules applied, left/right/front/behind read off
the located centres refined from the full-resolution frames (`grounding.refine`). OUT/metrics.md holds the table beside the thesis's.
"""
from __future__ import annotations

from common.cli import command_parser

from common.report import fail

import json
import sys
from pathlib import Path

import numpy as np
import torch

from grounding.atoms import predicate_index, predicates
from grounding.train.cache import FrameCache, open_caches
from grounding.train.trainer import Batches, TrainConfig, episode_observations, held_out_episodes
from grounding.models import load_checkpoint, model_name, save_checkpoint
from planner import Atom
from sim.dataset import DatasetError

THESIS = {"accuracy": 0.62, "precision": 0.44, "f1": 0.61, "tp": 48_000, "fp": 55_000}
"""The thesis's best grounder (its table 5.6), rounded as reported there."""


@torch.no_grad()
def score(model, cache: FrameCache, batch: int = 32, device: str = "cpu", index: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Per atom row of every observation (or of the observations `index`): probability, truth,
    predicate id (the atom's own, right and behind included), observation index, and the atom's text;
    "located": where the model located each object of each observation ((len(cache), N, 3), NaN where
    unscored or where the model does not locate)."""
    batches = Batches(cache, model.config.cameras, model.config.converse)
    own = [torch.tensor([predicate_index(Atom.parse(a).name) for a in e["atoms"]]) for e in cache.episodes]
    out = {"p": [], "y": [], "pred": [], "obs": [], "atom": []}
    model.eval()
    observations = np.arange(len(cache)) if index is None else np.asarray(index)
    located = np.full((len(cache), max(len(e["objects"]) for e in cache.episodes), 3), np.nan, np.float32)
    for lo in range(0, len(observations), batch):
        index = observations[lo:lo + batch]
        scene, rows, labels, *_ = batches.get(index)
        logits, positions = model({k: v.to(device) for k, v in scene.items()}, rows.to(device))
        p = torch.sigmoid(logits).cpu()
        if positions is not None:
            n = min(positions.shape[1], located.shape[1])
            located[index, :n] = positions[:, :n].cpu().numpy()
        for k, m in enumerate(index):
            e = int(batches.episode[m])
            n = len(own[e])
            out["p"].append(p[k, :n].numpy())
            out["y"].append(labels[k, :n].numpy())
            out["pred"].append(own[e].numpy())
            out["obs"].append(np.full(n, m))
            out["atom"].append(np.arange(n))
    return {**{k: np.concatenate(v) for k, v in out.items()}, "located": located}


def metrics(s: dict[str, np.ndarray], bins: int = 15) -> dict:
    q, t = s["p"] >= 0.5, s["y"] > 0.5
    per = {}
    for k, name in enumerate(predicates()):
        sel = s["pred"] == k
        if not sel.any():
            continue
        tp, fp = int((q & t & sel).sum()), int((q & ~t & sel).sum())
        fn, tn = int((~q & t & sel).sum()), int((~q & ~t & sel).sum())
        prec = tp / (tp + fp) if tp + fp else 1.0
        rec = tp / (tp + fn) if tp + fn else 1.0
        f1 = 2 * tp / (2 * tp + fp + fn) if tp + fp + fn else 1.0
        per[name] = {"base_rate": (tp + fn) / sel.sum(), "accuracy": (tp + tn) / sel.sum(), "precision": prec,
                     "recall": rec, "f1": f1, "tp": tp, "fp": fp, "fn": fn, "tn": tn, "atoms": int(sel.sum())}
    tp, fp = int((q & t).sum()), int((q & ~t).sum())
    fn, tn = int((~q & t).sum()), int((~q & ~t).sum())
    wrong = np.bincount(s["obs"], weights=(q != t).astype(float), minlength=int(s["obs"].max()) + 1)
    observed = np.bincount(s["obs"], minlength=int(s["obs"].max()) + 1) > 0
    edges = np.linspace(0, 1, bins + 1)
    which = np.clip(np.digitize(s["p"], edges[1:-1]), 0, bins - 1)
    ece, diagram = 0.0, []
    for b in range(bins):
        sel = which == b
        if sel.any():
            conf, acc = float(s["p"][sel].mean()), float(t[sel].mean())
            ece += sel.mean() * abs(conf - acc)
            diagram.append((float(edges[b]), float(edges[b + 1]), conf, acc, int(sel.sum())))
    return {"macro_f1": float(np.mean([v["f1"] for v in per.values()])), "per_predicate": per,
            "accuracy": (tp + tn) / len(t), "precision": tp / (tp + fp) if tp + fp else 1.0,
            "recall": tp / (tp + fn) if tp + fn else 1.0, "f1": 2 * tp / max(1, 2 * tp + fp + fn),
            "totals": {"tp": tp, "tn": tn, "fp": fp, "fn": fn},
            "exact_state": float((wrong[observed] == 0).mean()), "ece": float(ece), "reliability": diagram}


def fit_calibration(s: dict[str, np.ndarray], steps: int = 100) -> tuple[np.ndarray, np.ndarray]:
    """Per row predicate (right and behind are read as left and front), the temperature T > 0 and
    bias b of logit / T + b that minimise the NLL of its atoms (Platt scaling; 1 and 0 where it
    has none). Balanced training inflates rare predicates; the bias moves their threshold back."""
    from grounding.atoms import CONVERSE
    logit = torch.from_numpy(np.log(np.clip(s["p"], 1e-7, 1 - 1e-7)) - np.log(np.clip(1 - s["p"], 1e-7, 1))).double()
    y = torch.from_numpy(s["y"]).double()
    names = predicates()
    row = np.array([predicate_index(CONVERSE.get(names[k], names[k])) for k in range(len(names))])[s["pred"]]
    T, b = np.ones(len(names)), np.zeros(len(names))
    for k in range(len(names)):
        sel = torch.from_numpy(row == k)
        if not sel.any():
            continue
        z, t = logit[sel], y[sel]
        params = torch.zeros(2, dtype=torch.float64, requires_grad=True)     # log(1 / T), b
        opt = torch.optim.LBFGS([params], max_iter=steps, line_search_fn="strong_wolfe")

        def closure():
            opt.zero_grad()
            loss = torch.nn.functional.binary_cross_entropy_with_logits(z * params[0].exp() + params[1], t)
            loss.backward()
            return loss
        opt.step(closure)
        a, b[k] = params.detach().tolist()
        T[k] = float(np.exp(-a))
    return T, b


def held_out_scores(model, extra: dict, train_cache: FrameCache) -> tuple[dict[str, np.ndarray] | None, list[int]]:
    """`score` on the training episodes that the checkpoint's training (its `extra`) held out for
    validation, and those episodes (None and [] when it held out none)."""
    cfg = TrainConfig(**extra.get("train", {}))
    held = held_out_episodes(train_cache, cfg.val_fraction, cfg.seed)
    return (score(model, train_cache, index=episode_observations(train_cache, held)) if held else None), held


def calibrate(model, s: dict[str, np.ndarray]) -> None:
    """Fit `model`'s temperatures and biases (`fit_calibration`) on scores `s` made with none."""
    T, b = fit_calibration(s)
    model.temperature[:] = torch.from_numpy(T).float()
    model.bias[:] = torch.from_numpy(b).float()


def report(m: dict, out: Path, s: dict, cache: FrameCache, title: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from common.figures import save_figure
    from common.files import atomic_write_text
    names = list(m["per_predicate"])
    fig, ax = plt.subplots(figsize=(8, 3.5))
    ax.bar(names, [m["per_predicate"][n]["f1"] for n in names])
    ax.axhline(0.9, color="gray", ls="--", lw=0.6)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("F1")
    ax.set_title(f"{title}: macro-F1 {m['macro_f1']:.3f}", fontsize=9)
    plt.setp(ax.get_xticklabels(), rotation=45, ha="right")
    fig.tight_layout()
    save_figure(fig, out / "per_predicate.png")
    fig, ax = plt.subplots(figsize=(4, 4))
    ax.plot([0, 1], [0, 1], color="gray", lw=0.6)
    d = m["reliability"]
    ax.plot([x[2] for x in d], [x[3] for x in d], marker="o")
    ax.set_xlabel("predicted probability")
    ax.set_ylabel("observed frequency")
    ax.set_title(f"reliability, ECE {m['ece']:.3f}", fontsize=9)
    fig.tight_layout()
    save_figure(fig, out / "reliability.png")
    # the worst false positives and negatives, with the front camera
    q, t = s["p"] >= 0.5, s["y"] > 0.5
    fp, fn = np.flatnonzero(q & ~t), np.flatnonzero(~q & t)
    worst = [(i, "FP") for i in fp[np.argsort(-s["p"][fp])][:6]] + [(i, "FN") for i in fn[np.argsort(s["p"][fn])][:6]]
    if worst:
        cols = 6
        rows = (len(worst) + cols - 1) // cols
        fig, axes = plt.subplots(rows, cols, figsize=(2.2 * cols, 2.5 * rows), squeeze=False)
        for a in axes.flat:
            a.axis("off")
        rgb = cache.array("rgb")
        for a, (i, kind) in zip(axes.flat, worst):
            m_obs = int(s["obs"][i])
            e = cache.episodes[cache.episode_of(m_obs)]
            a.imshow(rgb[m_obs, 0])
            a.set_title(f"{kind} p={s['p'][i]:.2f}\n{e['atoms'][int(s['atom'][i])]}", fontsize=6,
                        color="red" if kind == "FP" else "blue")
        fig.tight_layout()
        save_figure(fig, out / "worst.png")
    lines = [f"# Grounding: {title}", "", "| predicate | base rate | accuracy | precision | recall | F1 |",
             "|---|---|---|---|---|---|"]
    for n, v in m["per_predicate"].items():
        lines.append(f"| {n} | {v['base_rate']:.3f} | {v['accuracy']:.3f} | {v['precision']:.3f} | {v['recall']:.3f} | "
                     f"{v['f1']:.3f} |")
    tt = m["totals"]
    lines += ["", "| | accuracy | precision | F1 | TP | FP | FN | TN | macro-F1 | exact state | ECE |",
              "|---|---|---|---|---|---|---|---|---|---|---|",
              f"| this model | {m['accuracy']:.3f} | {m['precision']:.3f} | {m['f1']:.3f} | {tt['tp']} | {tt['fp']} | "
              f"{tt['fn']} | {tt['tn']} | {m['macro_f1']:.3f} | {m['exact_state']:.3f} | {m['ece']:.3f} |",
              f"| thesis (table 5.6) | {THESIS['accuracy']} | {THESIS['precision']} | {THESIS['f1']} | ~{THESIS['tp']} | "
              f"~{THESIS['fp']} | - | - | - | - | - |", ""]
    atomic_write_text(out / "metrics.md", "\n".join(lines))


def main(argv: list[str] | None = None) -> int:
    ap = command_parser(__doc__, prog="python -m grounding.evaluate", epilog=1)
    ap.add_argument("checkpoint")
    ap.add_argument("--data", required=True, help="frame cache of the split to score (several: comma-separated)")
    ap.add_argument("--out", required=True)
    ap.add_argument("--json", help="also write the metrics here")
    ap.add_argument("--calibrate", metavar="VAL", help="fit per-predicate temperatures and biases on this cache first")
    ap.add_argument("--consistency", default="none", metavar="RULES",
                    help="apply grounding.consistency's rules to every observation's state first: none (default, the "
                         "model's own probabilities), default (what the learned grounder does), all, or rules joined by '+'")
    ap.add_argument("--frames", metavar="CACHE",
                    help="a frame cache of the same episodes at the cameras' own resolution (python -m grounding.train.cache "
                         "--size 128): the located centres are refined from it (grounding.refine) before the rules, as "
                         "the learned grounder does live")
    ap.add_argument("--head", metavar="FILE",
                    help="with --frames: a parts head (grounding.parts_head) revises its predicates from the refined "
                         "parts before the rules, as the learned grounder does live with the head beside its checkpoint")
    ap.add_argument("--calibrate-held-out", metavar="TRAIN",
                    help="fit them on the training cache's episodes that training held out for validation")
    args = ap.parse_args(argv)
    from common.files import atomic_write_text
    out = Path(args.out)
    try:
        model, extra = load_checkpoint(args.checkpoint)
        if args.calibrate or args.calibrate_held_out:
            model.temperature[:] = 1.0
            model.bias[:] = 0.0
            if args.calibrate:
                fitted_on = args.calibrate
                s = score(model, open_caches(args.calibrate))
            else:
                s, held = held_out_scores(model, extra, open_caches(args.calibrate_held_out))
                if not held:
                    raise ValueError(f"{args.checkpoint}: its training held out no episodes")
                fitted_on = f"{args.calibrate_held_out} (held-out episodes {held})"
            calibrate(model, s)
            save_checkpoint(out / "calibrated.safetensors", model, model_name(model), {**extra, "calibrated_on": fitted_on})
        from grounding.consistency import on_scores, parse_rules
        rules = parse_rules(args.consistency)
        cache = open_caches(args.data)
        s = score(model, cache)
        if args.head and not args.frames:
            raise ValueError("--head reads the refined parts: give --frames too")
        if args.frames:
            from grounding import parts_head
            from grounding.refine import RefineConfig, refine_cached
            head = parts_head.load(args.head, args.checkpoint) if args.head else None
            parts = refine_cached(open_caches(args.frames), s["located"], cache,
                                  RefineConfig() if head is None else head.refine)     # as the head was fitted
            if head is not None:
                from grounding.train import fit_head
                s["p"] = fit_head.revise_scores(head, s, parts, cache).astype(s["p"].dtype)
            s["located"], s["extents"] = parts.centres, parts.extents
        if rules:
            s["p"] = on_scores(s, cache, rules).astype(s["p"].dtype)
    except (DatasetError, ValueError) as err:
        return fail(err)
    m = metrics(s)
    out.mkdir(parents=True, exist_ok=True)
    report(m, out, s, cache, Path(args.checkpoint).stem)
    text = json.dumps(m, indent=1, default=float)
    atomic_write_text(out / "metrics.json", text)
    if args.json:
        atomic_write_text(Path(args.json), text)
    print(f"macro-F1 {m['macro_f1']:.3f}  precision {m['precision']:.3f}  exact state {m['exact_state']:.3f}  "
          f"ECE {m['ece']:.3f}  -> {out / 'metrics.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

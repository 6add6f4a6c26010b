"""What the domain's definitions buy a grounder (`grounding.consistency`), rule by rule.

    python benchmarks/grounding_consistency.py grounding/checkpoints/grounder.safetensors \\
        --data data/cache/val-64 --out FILE.md [--rules 'none;clear;all']

Scores every observation of the cache once (`grounding.evaluate.score`), then recomputes the
metrics (`grounding.evaluate.metrics`) with each set of rules applied to every observation's state:
macro-F1, the worst predicate's F1, exact state, precision and ECE. A set is `none`, `all`, one
rule or rules joined by `+`. Choose on a validation cache; report the chosen set on the test split.
`--sigmas`: the `geometry` rule's spread, each value with the default rules (the NLL of left/right/front/
behind says which value is calibrated: `grounding.consistency.GEOMETRY_SIGMA`).
`--frames`: a frame cache of the same episodes at the cameras' own resolution (python -m grounding.train.cache
--size 128); every rule set with `geometry` then gets a second row, its positions refined from those
frames (`grounding.refine`), and the spreads are tried on both. `--refine 'LABEL:JSON'` (repeatable) adds
rows refined with other `RefineConfig` fields, e.g. `--refine 'no table cut:{"table_cut": 0, "skip_types": []}'`.
`--head FILE` (with `--frames`, repeatable): rows whose probabilities a parts head (`grounding.parts_head`)
revised from the default refinement's parts before the rules, labelled `+ head` (or `+ LABEL` with
`LABEL=FILE`), the parts refined as that head was fitted (`PartsHead.refine`). With `--frames`, a last table
compares the atoms that name an object the refinement did not find (`grounding.grounder.unseen`) with the rest:
each predicate's error rate, for every refinement.
"""
from __future__ import annotations

from common.cli import command_parser

from common.report import command_line, fail

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from grounding.consistency import DEFAULT_RULES, RULES, on_scores, parse_rules  # noqa: E402


def rule_sets(text: str) -> list[tuple[str, tuple[str, ...]]]:
    """(label, rules) of each ';'-separated set (`grounding.consistency.parse_rules`)."""
    try:
        return [(item, parse_rules(item)) for item in [t.strip() for t in text.split(";") if t.strip()]]
    except ValueError as err:
        raise SystemExit(f"error: --rules: {err}") from None


def wrong_observations(s: dict, p) -> dict[int, float]:
    """predicate id -> the share of observations with at least one of its atoms wrong at 0.5."""
    import numpy as np
    bad = (np.asarray(p) >= 0.5) != (s["y"] > 0.5)
    n = int(s["obs"].max()) + 1
    return {int(k): float(np.unique(s["obs"][bad & (s["pred"] == k)]).size / n) for k in np.unique(s["pred"])}


def unseen_rates(s: dict, p, parts, cache) -> tuple[float, dict[int, tuple[float, int, float, int]]]:
    """(the share of observations with an object the refinement did not find, predicate id -> (error rate and
    atom count of the atoms naming such an object, the same of the rest)), at 0.5: `parts` of `refine_cached`."""
    import numpy as np
    from grounding.grounder import unseen
    from grounding.refine import Parts, RefineConfig
    from planner import Atom
    bad = (np.asarray(p) >= 0.5) != (s["y"] > 0.5)
    flagged = np.zeros(len(bad), bool)
    bounds = np.flatnonzero(np.diff(s["obs"])) + 1
    args, observations = {}, 0
    for lo, hi in zip(np.r_[0, bounds], np.r_[bounds, len(bad)]):
        m = int(s["obs"][lo])
        e = cache.episode_of(m)
        ep = cache.episodes[e]
        if e not in args:
            args[e] = [set(Atom.parse(a).args) for a in ep["atoms"]]
        n = len(ep["objects"])
        lost = unseen(Parts(parts.centres[m, :n], parts.extents[m, :n], parts.shapes[m, :n], parts.table[m]),
                      ep["objects"], ep["types"], RefineConfig())
        observations += bool(lost)
        if lost:
            flagged[lo:hi] = [bool(lost & args[e][k]) for k in s["atom"][lo:hi]]
    rates = {}
    for k in np.unique(s["pred"]):
        sel = s["pred"] == k
        u, v = sel & flagged, sel & ~flagged
        rates[int(k)] = (float(bad[u].mean()) if u.any() else float("nan"), int(u.sum()),
                         float(bad[v].mean()) if v.any() else float("nan"), int(v.sum()))
    return observations / (len(bounds) + 1), rates


def refine_option(text: str):
    """(label, RefineConfig) of a `--refine 'LABEL:JSON'` value (ValueError naming what is wrong)."""
    import json
    from dataclasses import fields
    from grounding.refine import RefineConfig
    label, sep, body = text.partition(":")
    try:
        overrides = json.loads(body) if sep else None
    except json.JSONDecodeError as err:
        raise ValueError(f"--refine {text!r}: not JSON after the label ({err})") from None
    known = {f.name for f in fields(RefineConfig)}
    if not isinstance(overrides, dict) or not label.strip() or set(overrides) - known:
        raise ValueError(f"--refine {text!r}: LABEL:{{field: value}} with fields of RefineConfig ({', '.join(sorted(known))})")
    for key in ("brightness", "skip_types"):
        if key in overrides:
            overrides[key] = tuple(overrides[key])
    return label.strip(), RefineConfig(**overrides)


def main(argv: list[str] | None = None) -> int:
    ap = command_parser(__doc__, epilog=2)
    ap.add_argument("checkpoint", help="a grounding checkpoint")
    ap.add_argument("--data", required=True, help="a frame cache (python -m grounding.train.cache)")
    ap.add_argument("--out", help="the Markdown table (default: print it)")
    ap.add_argument("--rules", default="none;" + ";".join(RULES) + ";all",
                    help="';'-separated rule sets: none, all, default, a rule, or rules joined by '+' (default: none, each, all)")
    ap.add_argument("--sigmas", default="", help="comma-separated spreads (m) of the geometry rule to compare, "
                                                 "the default rules applied (default: none)")
    ap.add_argument("--frames", help="a frame cache of the same episodes at full resolution: also rows with the "
                                     "located centres refined (grounding.refine)")
    ap.add_argument("--refine", action="append", default=[], metavar="LABEL:JSON",
                    help="with --frames: also rows refined with these RefineConfig fields (repeatable)")
    ap.add_argument("--head", action="append", default=[], metavar="[LABEL=]FILE",
                    help="with --frames: also rows revised by this parts head (repeatable)")
    ap.add_argument("--title", default="Consistency rules")
    ap.add_argument("--note", default="")
    args = ap.parse_args(argv)
    sets = rule_sets(args.rules)
    if args.head and not args.frames:
        raise SystemExit("error: --head reads the refined parts: give --frames too")
    try:
        sigmas = [float(x) for x in args.sigmas.split(",") if x.strip()]
    except ValueError:
        raise SystemExit(f"error: --sigmas: comma-separated numbers, got {args.sigmas!r}") from None
    if any(x <= 0 for x in sigmas):
        raise SystemExit("error: --sigmas: positive spreads (m)")

    from grounding.atoms import predicates
    from grounding.train.cache import FrameCache
    from grounding.evaluate.metrics import metrics, score
    from grounding.models import load_checkpoint
    from sim.dataset import DatasetError
    try:
        model, _ = load_checkpoint(args.checkpoint)
        cache = FrameCache(args.data)
    except (DatasetError, OSError, ValueError) as err:
        return fail(err)
    s = score(model, cache)
    if args.frames:
        from grounding.refine import RefineConfig, refine_cached
        try:
            configs = [("refined", RefineConfig())] + [refine_option(text) for text in args.refine]
            frames = FrameCache(args.frames)
            variants, found, by_config = [], {}, {}
            for name, config in configs:
                parts = by_config[config] = refine_cached(frames, s["located"], cache, config, progress=True)
                variants.append((name, {**s, "located": parts.centres, "extents": parts.extents}))
                found[name] = parts
            from grounding import parts_head
            from grounding.train import fit_head
            for text in args.head:
                label, _, path = text.rpartition("=")
                head = parts_head.load(path, args.checkpoint)
                if head.refine not in by_config:
                    by_config[head.refine] = refine_cached(frames, s["located"], cache, head.refine, progress=True)
                parts = by_config[head.refine]
                variants.append((f"refined + {label or 'head'}", {**s, "located": parts.centres, "extents": parts.extents,
                                                                  "p": fit_head.revise_scores(head, s, parts, cache)}))
                found[f"refined + {label or 'head'}"] = parts
        except (DatasetError, ValueError) as err:
            return fail(err)
        refined = variants[0][1]
        sets = [row for label, rules in sets for row in
                [(label, rules, s)] + ([(f"{label} + {name}", rules, v) for name, v in variants]
                                       if "geometry" in rules else [])]
    else:
        sets = [(label, rules, s) for label, rules in sets]
    lines = [f"# {args.title}", ""] + ([args.note, ""] if args.note else [])
    command = command_line(__file__, argv)
    lines += [f"Regenerate: `{command}`", "",
              f"Checkpoint `{args.checkpoint}`, cache `{args.data}` ({int(s['obs'].max()) + 1} observations, "
              f"{len(s['p'])} atoms).", "",
              "| rules | macro-F1 | worst F1 (predicate) | exact state | precision | ECE | on | above | left | front | ground | clear | free |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for label, rules, scores in sets:
        m = metrics({**s, "p": on_scores(scores, cache, rules)})
        per = m["per_predicate"]
        worst = min(per, key=lambda k: per[k]["f1"])
        f = lambda k: f"{per[k]['f1']:.3f}" if k in per else "-"   # noqa: E731
        lines.append(f"| {label} | {m['macro_f1']:.4f} | {per[worst]['f1']:.3f} ({worst}) | {m['exact_state']:.3f} | "
                     f"{m['precision']:.4f} | {m['ece']:.4f} | {f('on')} | {f('above')} | {f('left')} | {f('front')} | {f('ground')} | "
                     f"{f('clear')} | {f('free')} |")
        print(lines[-1], flush=True)
    lines += ["", "Where whole states go wrong: the share of observations with at least one wrong atom of each predicate "
              "(a wrong observation can count under several).", "",
              "| predicate | " + " | ".join(label for label, *_ in sets) + " |", "|---|" + "---|" * len(sets)]
    wrong = {label: wrong_observations(s, on_scores(scores, cache, rules)) for label, rules, scores in sets}
    for k, name in enumerate(predicates()):
        if (s["pred"] == k).any():
            lines.append(f"| {name} | " + " | ".join(f"{wrong[label][k]:.3f}" for label, *_ in sets) + " |")
    if args.frames:
        lines += ["", "Atoms naming an object the refinement did not find (`grounding.grounder.unseen`) against the rest: each "
                  "predicate's error rate at 0.5 (atoms), the default rules applied.", "",
                  "| positions | observations with one | " + " | ".join(predicates()) + " |",
                  "|---|---|" + "---|" * len(predicates())]
        for name, parts in found.items():
            v = next(v for n, v in variants if n == name)
            share, rates = unseen_rates(s, on_scores(v, cache, DEFAULT_RULES), parts, cache)
            cell = lambda k: (f"{rates[k][0]:.3f} ({rates[k][1]}) / {rates[k][2]:.4f}" if k in rates else "-")  # noqa: E731
            lines.append(f"| {name} | {share:.3f} | " + " | ".join(cell(k) for k in range(len(predicates()))) + " |")
    if sigmas:
        import numpy as np
        horizontal = np.isin(s["pred"], [predicates().index(n) for n in ("left", "right", "front", "behind")])
        y = s["y"][horizontal] > 0.5
        lines += ["", "The geometry rule's spread, the default rules applied (NLL: of the left/right/front/behind atoms).", "",
                  "| positions | sigma (m) | NLL | exact state | macro-F1 | ECE |", "|---|---|---|---|---|---|"]
        for positions, scores in [("located", s)] + ([("refined", refined)] if args.frames else []):
            for sigma in sigmas:
                p = on_scores(scores, cache, DEFAULT_RULES, sigma)
                q = np.clip(p[horizontal], 1e-6, 1 - 1e-6)
                nll = float(-np.mean(np.where(y, np.log(q), np.log(1 - q))))
                m = metrics({**s, "p": p})
                lines.append(f"| {positions} | {sigma:g} | {nll:.4f} | {m['exact_state']:.3f} | {m['macro_f1']:.4f} | "
                             f"{m['ece']:.4f} |")
                print(lines[-1], flush=True)
    text = "\n".join(lines) + "\n"
    if args.out:
        from common.files import atomic_write_text
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(Path(args.out), text)
        print(f"wrote {args.out}")
    else:
        print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

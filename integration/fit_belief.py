"""python -m integration.fit_belief: the belief's models (`integration.belief.BeliefModel`), fitted on
fit-range episodes whose logs hold each grounding's true atoms:

    python -m integration.benchmark --tasks tasks --episodes 6 --range fit --grounding learned \\
        --policy learned --record-truth --out runs/belief-fit
    python -m integration.fit_belief runs/belief-fit --out integration/belief.json

- base rates: the share of true candidate atoms per predicate over every grounding;
- per action, how often its PDDL effects hold in the next grounding's truth when the executor
  reported it done, and when it reported it failed (Laplace-smoothed counts);
- per observation key (`scene/predicate:type`, the type of the atom's last argument, where it
  has at least `--min-atoms` readings, and `scene/predicate`), the reliability weight in
  [0, 1], and per predicate the share of evidence an atom naming an executed action's argument
  carries over it: each the value that maximises the log-likelihood of the truth under the
  belief replayed through each episode's readings and actions, on a grid of `--grid` steps
  (the weights, then the shares, then the weights again); then, the scene's held, the weights
  of inspections' readings (`inspect/predicate:type`, over the episodes with inspections).

Only episodes of the fit range are read (the range named in each episode's result file); a
run of another range is refused (exit 2).
"""
from __future__ import annotations

import json
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

from common.cli import command_parser
from common.report import fail
from integration.belief import Belief, BeliefModel
from planner import Action, Atom, action_effects, load_domain


class FitError(ValueError):
    """A run that cannot be fitted on; the message names the file."""


def episodes(runs: list[Path]) -> list[list[dict]]:
    """The event lists of every logged fit-range episode under the runs (`integration.benchmark
    --record-truth` layout: RUN/logs/<mode>/<task>/<seed>/log.jsonl beside RUN/episodes/...)."""
    from integration.artifacts import read_log
    out = []
    for run in runs:
        logs = sorted(run.glob("logs/*/*/*/log.jsonl"))
        if not logs:
            raise FitError(f"{run}: no episode logs (run integration.benchmark --range fit --record-truth --out {run})")
        for log in logs:
            mode, task, seed = log.parts[-4:-1]
            result = run / "episodes" / mode / task / f"{seed}.json"
            if not result.is_file():
                continue                                     # an episode still running or killed: no result yet
            split = json.loads(result.read_text()).get("range")
            if split != "fit":
                raise FitError(f"{result}: an episode of the {split} range; the belief is fitted on the fit range only")
            events = read_log(log)
            if not any("truth" in e for e in events if e["event"] == "grounding"):
                raise FitError(f"{log}: its groundings hold no truth (rerun with --record-truth)")
            out.append(events)
    return out


def base_rates(eps: list[list[dict]]) -> dict[str, float]:
    true, total = defaultdict(int), defaultdict(int)
    for events in eps:
        for e in events:
            if e["event"] == "grounding":
                truth = set(e["truth"])
                for a in e["probabilities"]:
                    p = Atom.parse(a).name
                    total[p] += 1
                    true[p] += a in truth
    return {p: round((true[p] + 0.5) / (total[p] + 1.0), 6) for p in sorted(total)}


def reliabilities(eps: list[list[dict]]) -> tuple[dict[str, float], dict[str, float], dict]:
    """(done, failed, counts): per action name the smoothed share of its executions whose effects
    hold in the next grounding's truth, by the executor's report."""
    domain = load_domain("tabletop")
    counts = defaultdict(lambda: [0, 0])          # (name, completed) -> [effects held, executions]
    for events in eps:
        objects = next(e["objects"] for e in events if e["event"] == "start")
        outcome = None
        for e in events:
            if e["event"] == "outcome":
                outcome = e
            elif e["event"] == "grounding" and outcome is not None:
                action = Action.parse(outcome["action"])
                added, deleted = action_effects(domain, objects, action)
                truth = {(x.name, *x.args) for x in map(Atom.parse, e["truth"])}
                held = added <= truth and not (deleted - added) & truth
                c = counts[(action.name, bool(outcome["completed"]))]
                c[0] += held
                c[1] += 1
                outcome = None
    done = {n: round((k + 1) / (m + 2), 4) for (n, ok), (k, m) in sorted(counts.items()) if ok}
    failed = {n: round((k + 1) / (m + 2), 4) for (n, ok), (k, m) in sorted(counts.items()) if not ok}
    return done, failed, {f"{n} {'done' if ok else 'failed'}": v for (n, ok), v in sorted(counts.items())}


def replay(events: list[dict], model: BeliefModel) -> tuple[list[Atom], np.ndarray]:
    """The candidate atoms of an episode and the summed log-likelihood of each one's truth under
    the belief after every grounding, replayed through the logged readings and actions."""
    objects = next(e["objects"] for e in events if e["event"] == "start")
    belief = Belief(objects, model)
    ll = np.zeros(len(belief.atoms))
    for i, e in enumerate(events):
        if e["event"] == "outcome":
            belief.predict(Action.parse(e["action"]), bool(e["completed"]))
        elif e["event"] == "grounding":
            unread = set(e.get("unread", ()))          # as the loop fuses it (integration.loop.Episode.ground)
            readings = {Atom.parse(a): p for a, p in e["probabilities"].items() if a not in unread}
            if e.get("view") == "inspect":             # an inspection reads the atoms of what it looked at
                looked = next((set(x["objects"]) for x in events[i + 1:] if x["event"] == "inspection"), None)
                if looked is not None:
                    readings = {a: p for a, p in readings.items() if looked & set(a.args)}
            belief.update(readings, e.get("view", "scene"), e.get("unseen", ()))
            true = set(e["truth"])
            truth = np.array([str(a) in true for a in belief.atoms])
            ll += np.where(truth, np.log(belief.p), np.log1p(-belief.p))
    return belief.atoms, ll


def key_of(atom: Atom, objects: dict[str, str], view: str = "scene") -> tuple[str, str]:
    """(specific, generic) observation keys of an atom (`BeliefModel.weight`)."""
    generic = f"{view}/{atom.name}"
    return (f"{generic}:{objects[atom.args[-1]]}" if atom.args else generic), generic


def sweep(eps: list[list[dict]], grid: np.ndarray, model_at, keys_of,
          view: str | None = None) -> tuple[dict[str, np.ndarray], dict[str, int]]:
    """Per key, the log-likelihood of the truth over every episode with the model `model_at(v)`
    for each grid value v (`keys_of(atom, objects)`: the keys an atom's log-likelihood counts
    towards), and each key's readings (the groundings of `view`; None: every grounding)."""
    totals: dict[str, np.ndarray] = defaultdict(lambda: np.zeros(len(grid)))
    readings: dict[str, int] = defaultdict(int)
    for events in eps:
        objects = next(e["objects"] for e in events if e["event"] == "start")
        n = sum(e["event"] == "grounding" and (view is None or e.get("view", "scene") == view) for e in events)
        if view is not None and not n:
            continue                                 # no reading of that view: nothing its weights change
        for j, v in enumerate(grid):
            atoms, ll = replay(events, model_at(float(v)))
            for a, x in zip(atoms, ll):
                for key in keys_of(a, objects):
                    totals[key][j] += x
                    readings[key] += n * (j == 0)
    return totals, readings


def fit(eps: list[list[dict]], grid: int = 21, min_atoms: int = 200) -> tuple[BeliefModel, dict]:
    """The fitted model and a report (counts, log-likelihood per key). Coordinate ascent: the
    reading weights with every atom's evidence carried, then the carried shares, then the weights."""
    if not eps:
        raise FitError("no fit-range episodes to fit on")
    rates = base_rates(eps)
    done, failed, counts = reliabilities(eps)
    ws = np.linspace(0.0, 1.0, grid)
    base = BeliefModel(effects_done=done, effects_failed=failed, base_rates=rates)

    def best(totals, readings, least=0):       # a key the grid does not change keeps the default
        return {k: round(float(ws[int(np.argmax(t))]), 4) for k, t in sorted(totals.items())
                if (":" not in k or readings[k] >= least) and np.ptp(t) > 1e-9}

    def fit_weights(carry):
        totals, readings = sweep(eps, ws, lambda w: BeliefModel(**{**base.__dict__, "carry": carry,
                                                                    "default_weight": w}), key_of)
        return best(totals, readings, min_atoms), totals, readings

    weights, _, _ = fit_weights({})
    totals_c, _ = sweep(eps, ws, lambda c: BeliefModel(**{**base.__dict__, "weights": weights, "default_carry": c}),
                        lambda a, objects: (a.name,))
    carry = best(totals_c, {})
    weights, totals, readings = fit_weights(carry)
    # inspections' readings: their own weights, with the scene's fitted ones held
    totals_i, readings_i = sweep(eps, ws, lambda w: BeliefModel(**{**base.__dict__, "weights": weights, "carry": carry,
                                                                  "default_weight": w}),
                                 lambda a, objects: key_of(a, objects, "inspect"), view="inspect")
    inspect = best(totals_i, readings_i, min_atoms)
    weights = {**weights, **inspect}
    totals, readings = {**totals, **totals_i}, {**readings, **readings_i}
    model = BeliefModel(**{**base.__dict__, "weights": weights, "carry": carry})
    report = {"episodes": len(eps), "executions": counts, "readings": dict(sorted(readings.items())),
              "log_likelihood": {k: {"best": round(float(t.max()), 3), "at_1": round(float(t[-1]), 3),
                                     "at_0": round(float(t[0]), 3)} for k, t in sorted(totals.items())},
              "carry_log_likelihood": {k: {"best": round(float(t.max()), 3), "at_1": round(float(t[-1]), 3)}
                                       for k, t in sorted(totals_c.items())}}
    return model, report


def main(argv: list[str] | None = None) -> int:
    ap = command_parser(__doc__, prog="python -m integration.fit_belief", epilog=1)
    ap.add_argument("runs", nargs="+", help="integration.benchmark output directories of fit-range runs with --record-truth")
    ap.add_argument("--out", required=True, help="the model's JSON file (integration.belief.BeliefModel)")
    ap.add_argument("--grid", type=int, default=21, help="weights tried in [0, 1] (default 21)")
    ap.add_argument("--min-atoms", type=int, default=200,
                    help="readings a predicate:type key needs for a weight of its own (default 200)")
    args = ap.parse_args(argv)
    try:
        if args.grid < 2:
            raise FitError(f"--grid must be >= 2, got {args.grid}")
        eps = episodes([Path(r) for r in args.runs])
        model, report = fit(eps, args.grid, args.min_atoms)
    except (FitError, OSError) as err:
        return fail(err)
    command = "python -m integration.fit_belief " + " ".join(argv if argv is not None else sys.argv[1:])
    model = BeliefModel(**{**model.__dict__, "fitted_on": f"{report['episodes']} fit-range episodes: {command}"})
    model.save(args.out)
    from common.files import atomic_write_text
    atomic_write_text(Path(args.out).with_suffix(".report.json"), json.dumps(report, indent=1))
    print(f"wrote {args.out} ({len(model.weights)} weights, {len(model.effects_done)} actions, "
          f"{report['episodes']} episodes) and its report")
    return 0


if __name__ == "__main__":
    sys.exit(main())

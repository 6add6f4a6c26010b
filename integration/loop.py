"""Ground, plan, act, monitor, replan: one episode of a task in the physics world.

    observe -> ground every candidate atom -> plan (tabletop domain, objects, grounded state, goal)
    -> execute the plan's next action -> observe and ground again -> monitor:
       the goal holds (per the grounding)                     -> stop
       the action's effects hold and the rest of the plan is
       still valid from the observed state                    -> go on with the plan
       otherwise                                              -> replan from the observed state
                                                                 (at most `replans` times)

The grounder and the skill executor are the Protocols of `integration.interfaces`; the loop
knows nothing else about them. Without a belief model each reading stands alone (an atom holds
when its probability is at least `threshold`). With one (`integration.belief`), readings are
fused into a belief carried across the episode: each executed action is predicted through its
PDDL effects, the state planned from and monitored against is the belief's most likely
consistent one, and where that state has no plan the next likeliest (up to `k_best`) are tried.
With a belief the goal also has to be seen before the loop stops: a goal literal that the latest
reading can see (`Belief.visible`) and reads the other way leaves the goal unconfirmed, and the loop
replans from the likeliest consistent state with the reading's values for those literals
(`goal_unconfirmed` when the budget is spent). With an inspection config as well
(`integration.inspection`), an atom that the next action or the goal depends on and that the
belief doubts sends the wrist camera over the objects it names before acting and before a replan,
and the grounder grounds again from there. At the end the simulator's own symbolic state (`true_atoms`)
scores the episode: a goal the grounding believes reached but the simulator does not is a
*false success*. Everything the loop does is an event (a dict) handed to `on_event`: the
terminal printer, the JSON-lines log and the storyboard are listeners.

Plans are optimal (A* with LM-cut, admissible) when that finishes within `optimal_time_limit`
(milliseconds on tabletop problems: docs/integration_benchmark/results.md), else lama-first's.
"""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from typing import Callable, Mapping, Sequence

import numpy as np

from planner import Action, Atom, Literal, Status, load_domain, make_problem, solve
from planner.validator import NotApplicable, apply_action
from sim.scene import opening_room
from sim.snapshot import free_spot

from integration.interfaces import Grounder, Outcome, SkillExecutor

Event = dict
Listener = Callable[[Event], None]


@dataclass(frozen=True)
class LoopConfig:
    replans: int = 3                    # replanning budget of an episode
    threshold: float = 0.5              # without a belief: an atom holds when its probability is at least this
    k_best: int = 5                     # with a belief: the likeliest consistent states tried for a plan
    see_goal: bool = True               # with a belief: stop only once the latest reading sees the goal
                                        # (False, an ablation: on the belief's state alone)
    optimal_time_limit: float = 2.0     # s for A* LM-cut; past it, lama-first plans
    fallback_time_limit: float = 30.0   # s for lama-first
    disturb_after: int | None = None    # disturb the world right after the K-th successful action
    disturb_settle: float = 0.6         # s of physics after a disturbance
    seed: int = 0                       # the disturbance's random choices
    record_truth: bool = False          # each grounding's true atoms in the log (fit-range runs: what
                                        # integration.fit_belief fits from; a "record" read of the truth)

    def __post_init__(self):
        if self.replans < 0:
            raise ValueError(f"replans must be >= 0, got {self.replans}")
        if not 0.0 < self.threshold < 1.0:
            raise ValueError(f"threshold must be in (0, 1), got {self.threshold}")
        if self.k_best < 1:
            raise ValueError(f"k_best must be >= 1, got {self.k_best}")
        if self.disturb_after is not None and self.disturb_after < 1:
            raise ValueError(f"disturb after=K needs K >= 1, got {self.disturb_after}")


@dataclass
class EpisodeResult:
    task: str
    seed: int
    success: bool = False            # the goal holds per the grounding and per the simulator
    believed: bool = False           # the grounding believes the goal holds at the end
    achieved: bool = False           # the simulator's symbolic state satisfies the goal at the end
    false_success: bool = False      # believed and not achieved
    reason: str = ""                 # why it failed (empty on success)
    cause: str | None = None         # a short failure class: no_plan, replans_exhausted, ...
    steps_done: int = 0              # plan steps whose effects were observed to hold
    actions: int = 0                 # actions executed (attempts)
    replans: int = 0
    inspections: int = 0             # wrist-camera inspections made (integration.inspection)
    plans: list[list[str]] = field(default_factory=list)
    disturbed: bool = False
    seconds: dict[str, float] = field(default_factory=lambda: {"ground": 0.0, "plan": 0.0, "monitor": 0.0,
                                                               "execute": 0.0, "inspect": 0.0})
    sim_seconds: float = 0.0         # simulated time of the episode (physics)
    wall_seconds: float = 0.0        # the whole episode, world building included
    truth_reads: dict[str, int] = field(default_factory=dict)
    """Reads of the simulator's truth by use (`sim.world.PRIVILEGED_USES`): learned + learned
    reads only for disturbances and the scorer."""

    @property
    def overhead(self) -> float:
        """(grounding + planning + monitoring) / execution wall time (inspections apart)."""
        s = self.seconds
        return (s["ground"] + s["plan"] + s["monitor"]) / max(s["execute"], 1e-9)

    def to_dict(self) -> dict:
        return {**asdict(self), "overhead": self.overhead}


def as_tuples(atoms) -> frozenset[tuple]:
    return frozenset((a.name, *a.args) for a in atoms)


def holds(goal: Sequence[Literal], atoms: frozenset[Atom]) -> bool:
    return all(g.holds(atoms) for g in goal)


class Episode:
    """One episode: `run()` returns an `EpisodeResult`. `world` is a settled `sim.world.World`
    of `scene`; `references` are the objects' reference images (for learned grounders); `belief`:
    a fitted `integration.belief.BeliefModel` (None: each reading stands alone)."""

    def __init__(self, world, task_name: str, goal: Sequence[Literal], objects: Mapping[str, str],
                 grounder: Grounder, executor: SkillExecutor, config: LoopConfig = LoopConfig(),
                 references: Mapping[str, np.ndarray] | None = None, seed: int = 0,
                 on_event: Listener | None = None, belief=None, inspection=None):
        self.world = world
        self.goal = list(goal)
        self.objects = dict(objects)
        self.grounder, self.executor = grounder, executor
        self.config = config
        self.references = dict(references or {})
        self.domain = load_domain("tabletop")
        self.rng = np.random.default_rng([config.seed, seed, 29])
        self.result = EpisodeResult(task_name, seed)
        self._listeners = [on_event] if on_event else []
        self._state: frozenset[Atom] | None = None
        self._alternatives: list[frozenset[Atom]] = []     # the belief's next likeliest states
        self._observations = 0
        self.belief = None
        if belief is not None:
            from integration.belief import Belief
            self.belief = Belief(self.objects, belief)
        self.inspector = None
        if inspection is not None:
            if belief is None:
                raise ValueError("inspection needs a belief (what it doubts is what it inspects)")
            from integration.inspection import Inspector
            self.inspector = Inspector(world, inspection, seed)
        self._inspected = 0                  # inspections since the last decision
        self._readings: dict[str, tuple[frozenset[Atom], frozenset[str], frozenset[Atom], frozenset[Atom] | None]] = {}
        # per view, the latest reading since the last scene one: its atoms, the objects its cameras did not find
        # (their atoms: not read), the atoms it could not read (a cup's `empty` where no camera sees its floor),
        # and the atoms it was about (an inspection's: those naming what it looked at; None: every atom)

    # --- events --------------------------------------------------------------------------------
    def emit(self, event: str, **data) -> None:
        e = {"event": event, "sim_time": round(float(self.world.time), 3), **data}
        for listener in self._listeners:
            listener(e)

    # --- the parts -----------------------------------------------------------------------------
    def ground(self, view: str = "scene", about: Sequence[str] | None = None) -> frozenset[Atom]:
        """Read the world (`view`: "scene", or "inspect" after an inspection's move, which reads only the atoms
        naming one of the objects it looked at, `about`) into the state."""
        t = time.perf_counter()
        obs = self.world.observe() if self.grounder.needs_observation else None
        probs = self.grounder.ground(obs, self.objects, self.references)
        read = None
        if about is not None:
            read = frozenset(a for a in probs if set(a.args) & set(about))
            probs = {a: p for a, p in probs.items() if a in read}
        extra = {}
        seen = frozenset(a for a, p in probs.items() if p >= self.config.threshold)
        unseen = frozenset(getattr(self.grounder, "unseen", ()))
        unread = frozenset(getattr(self.grounder, "unread", ()))
        if view == "scene":
            self._readings = {}
        self._readings[view] = (seen, unseen, unread, read)
        if self.belief is None:
            state = seen
        else:
            fused = self.belief.update({a: p for a, p in probs.items() if a not in unread}, view, unseen)
            offered = self.belief.states(self.config.k_best)
            state, self._alternatives = offered[0].atoms, [o.atoms for o in offered[1:]]
            extra = {"belief": self.belief.to_log(), "moved": fused["moved"], "unseen": sorted(unseen),
                     "unread": sorted(map(str, unread)),
                     "doubtful": {str(a): round(p, 4) for a, p in sorted(self.belief.doubtful().items())},
                     "log_probs": [round(o.log_prob, 3) for o in offered]}
        seconds = time.perf_counter() - t
        self.result.seconds["ground"] += seconds
        if self.config.record_truth:
            from sim.predicates import true_atoms
            with self.world.privileged("record"):
                extra["truth"] = sorted(map(str, true_atoms(self.world.snapshot())))
        before = self._state
        self.emit("grounding", index=self._observations, view=view, seconds=round(seconds, 5),
                  probabilities={str(a): round(float(p), 4) for a, p in sorted(probs.items())},
                  true=sorted(map(str, state)),
                  added=None if before is None else sorted(map(str, state - before)),
                  removed=None if before is None else sorted(map(str, before - state)), **extra)
        self._observations += 1
        self._state = state
        return state

    def plan(self, state: frozenset[Atom]) -> list[Action] | None:
        t = time.perf_counter()
        problem = make_problem(self.domain, self.objects, state, self.goal, name=self.result.task)
        planner = "optimal"
        result = solve(self.domain, problem, alias="optimal", time_limit=self.config.optimal_time_limit)
        if result.status in (Status.TIME_LIMIT, Status.MEMORY_LIMIT):
            planner = "lama-first"
            result = solve(self.domain, problem, alias="lama-first", time_limit=self.config.fallback_time_limit)
        seconds = time.perf_counter() - t
        self.result.seconds["plan"] += seconds
        plan = list(result.plan) if result.solved else None
        self.emit("plan", planner=planner, status=result.status.name.lower(), seconds=round(seconds, 5),
                  plan=None if plan is None else [str(a) for a in plan], message=result.message or "")
        if plan is not None:
            self.result.plans.append([str(a) for a in plan])
        return plan

    def inspect(self, action: Action | None) -> bool:
        """Inspect what the belief doubts among the atoms `action`'s precondition (None: none) and the
        goal name, the most doubtful atom first, one atom's objects a look, while the per-decision budget
        allows; True when the belief was read again."""
        from integration.inspection import doubtful, mattering
        if self.inspector is None:
            return False
        looked, tried = False, set()
        while self._inspected < self.inspector.config.per_decision:
            atoms = [a for a in doubtful(self.belief.probabilities(),
                                         mattering(self.domain, self.objects, action, self.goal),
                                         self.inspector.config)
                     if a not in tried and self.belief.visible(a, "inspect")]      # one a look can tell
            if not atoms:
                break
            atom = min(atoms, key=lambda a: (abs(self.belief.probability(a) - 0.5), str(a)))
            tried.add(atom)
            self._inspected += 1
            names = sorted(set(atom.args))
            seen = [self.grounder.positions[n] for n in names if n in self.grounder.positions]
            before = {str(atom): round(self.belief.probability(atom), 4)}
            if not seen:
                self.emit("inspection", atoms=before, objects=names, moved=False,
                          what="the grounder places none of them")
                continue
            moved, what, seconds = self.inspector.look(np.mean(seen, axis=0))
            self.result.seconds["inspect"] += seconds
            back = False
            if moved:
                self.result.inspections += 1
                self._state = self.ground("inspect", names)
                looked = True
                back, more = self.inspector.back()
                seconds += more
                self.result.seconds["inspect"] += more
            self.emit("inspection", atoms=before, objects=names, moved=moved, what=what, seconds=round(seconds, 3),
                      back=back, after={a: round(self.belief.probability(Atom.parse(a)), 4) for a in before})
        return looked

    def _replan(self, why: str) -> bool:
        """Count a replan that an inspection asked for; False (the episode ends) when the budget is spent."""
        r, c = self.result, self.config
        if r.replans >= c.replans:
            r.reason, r.cause = f"replanning budget ({c.replans}) spent; last: {why}", "replans_exhausted"
            return False
        r.replans += 1
        self.emit("replan", count=r.replans, budget=c.replans, reason=why)
        return True

    def plan_or_repair(self, state: frozenset[Atom]) -> tuple[list[Action] | None, frozenset[Atom]]:
        """A plan from `state`, else from the belief's next likeliest consistent states in turn
        (k-best repair); returns the plan (None: none from any) and the state it starts from. A next
        state in which the goal already holds is passed over: it would end the episode "done" on a less
        likely reading than the one that has no plan."""
        plan = self.plan(state)
        if plan is not None or self.belief is None:
            return plan, state
        for rank, other in enumerate(self._alternatives, start=2):
            flipped = sorted(f"-{a}" for a in state - other) + sorted(f"+{a}" for a in other - state)
            if holds(self.goal, other):
                self.emit("repair", rank=rank, solved=False, goal_holds=True, flipped=flipped)
                continue
            plan = self.plan(other)
            self.emit("repair", rank=rank, solved=plan is not None, flipped=flipped)
            if plan is not None:
                return plan, other
        return None, state

    def unconfirmed(self) -> dict[Atom, bool]:
        """The goal literals the latest readings see the other way (atom -> the reading's value): each literal
        by the most reliable view (fitted weight) whose reading since the last scene one read it; always empty
        without a belief, where the reading is the state."""
        if self.belief is None or not self.config.see_goal:
            return {}
        out = {}
        for g in self.goal:
            best = None                          # (weight, atoms) of the most reliable view that read it
            for view, (seen, unseen, unread, read) in self._readings.items():
                if (read is not None and g.atom not in read) or g.atom in unread \
                        or not self.belief.visible(g.atom, view, unseen):
                    continue
                w = self.belief.model.weight(view, g.atom.name, self.belief.objects[g.atom.args[-1]] if g.atom.args else None)
                if best is None or w > best[0]:
                    best = (w, seen)
            if best is not None and not g.holds(best[1]):
                out[g.atom] = g.atom in best[1]
        return out

    def _predict(self, state: frozenset[Atom], plan: Sequence[Action]) -> frozenset[tuple] | None:
        """The state after `plan` from `state` (tuples), or None when some step is not applicable."""
        s = as_tuples(state)
        try:
            for a in plan:
                s = apply_action(self.domain, self.objects, s, a)
        except NotApplicable:
            return None
        return s

    def _reaches_goal(self, state: frozenset[Atom], plan: Sequence[Action]) -> bool:
        end = self._predict(state, plan)
        if end is None:
            return False
        atoms = frozenset(Atom(t[0], *t[1:]) for t in end)
        return holds(self.goal, atoms)

    def monitor(self, before: frozenset[Atom], action: Action | None, after: frozenset[Atom],
                rest: Sequence[Action]) -> tuple[bool, bool]:
        """(effects hold, go on): whether `action`'s effects hold in the observed state `after`
        (None: no action, e.g. after a disturbance) and whether `rest` still reaches the goal."""
        t = time.perf_counter()
        b, a = as_tuples(before), as_tuples(after)
        expected = b if action is None else self._predict(before, [action])
        if expected is None:   # cannot happen for a plan made from `before`; reported, not assumed
            missing, unexpected, effects = [], [], False
        else:
            missing, unexpected = sorted((expected - b) - a), sorted((b - expected) & a)
            effects = not missing and not unexpected
        valid = effects and self._reaches_goal(after, rest)
        drift = sorted(map(str, after ^ frozenset(Atom(x[0], *x[1:]) for x in (expected or b))))
        seconds = time.perf_counter() - t
        self.result.seconds["monitor"] += seconds
        self.emit("monitor", action=None if action is None else str(action), effects_hold=effects,
                  missing=["(" + " ".join(x) + ")" for x in missing],
                  unexpected=["(" + " ".join(x) + ")" for x in unexpected],
                  plan_valid=valid, drift=drift, seconds=round(seconds, 5))
        return effects, valid

    def disturb(self) -> None:
        """Take what is held out of the hand, else pick a random clear movable object (one the goal
        names when there is one), and set it down upright at a free spot on the table in the
        robot's reach, contents and all. (A plain drop from the carrying height flips lids and
        spills cups: the goal becomes unreachable, which tests physics, not the monitor.)"""
        with self.world.privileged("disturbance"):
            self._disturb()

    def _disturb(self) -> None:
        from sim.predicates import true_atoms
        world = self.world
        snap = world.snapshot()
        movable = sorted(o.name for o in world.scene.objects if o.kind_info.movable)
        held = [n for n in movable if n in snap.held]
        clear = [n for n in movable if Atom("clear", n) in true_atoms(snap)]
        named = [n for n in clear if any(n in g.atom.args for g in self.goal)]
        if snap.held:
            world.set_arm_command(None, 0.08)          # the hand opens: nothing is held any more
        if snap.held and not held:                     # a fixture's handle let go is the disturbance
            name, what = None, f"released {', '.join(sorted(snap.held))}"
        else:
            name = held[0] if held else (str(self.rng.choice(named or clear)) if clear else None)
            what = "nothing to move"
        if name is not None:
            o = snap.objects[name]
            xy = free_spot(snap, float(np.linalg.norm(o.half_extents[:2])), self.rng, exclude=(name,),
                           keep_out=opening_room(world.scene))
            if xy is None:
                what = f"no free spot for {name}"
            else:
                world.place_object(name, xy[0], xy[1], float(self.rng.uniform(-np.pi, np.pi)))
                what = f"{'took' if held else 'moved'} {name}{' from the hand' if held else ''} to ({xy[0]:.3f}, {xy[1]:.3f})"
        world.step(self.config.disturb_settle)
        self.result.disturbed = True
        self.emit("disturbance", what=what)

    # --- the loop ------------------------------------------------------------------------------
    def run(self) -> EpisodeResult:
        r, c = self.result, self.config
        t_start, sim_start = time.perf_counter(), self.world.time
        self.emit("start", task=r.task, seed=r.seed, objects=self.objects, goal=[str(g) for g in self.goal],
                  grounder=self.grounder.name, executor=self.executor.name, config=asdict(c))
        state = self.ground()
        plan: list[Action] | None = None
        try:
            while True:
                if holds(self.goal, state):
                    if self.inspect(None):                     # a doubted goal atom, looked at before "done"
                        state, plan = self._state, None
                        if not holds(self.goal, state):
                            if not self._replan("an inspection: the goal does not hold"):
                                break
                            continue
                    unseen = self.unconfirmed()
                    if not unseen:
                        r.believed = True
                        break
                    what = " ".join(f"{'' if v else '-'}{a}" for a, v in sorted(unseen.items(), key=str))
                    self.emit("unconfirmed", reading=what,
                              belief={str(a): round(self.belief.probability(a), 4) for a in unseen})
                    offered = self.belief.states_given(unseen, self.config.k_best)
                    if r.replans >= c.replans or not offered:
                        r.reason = (f"the goal is believed but the reading sees {what} ("
                                    + (f"replanning budget {c.replans} spent)" if offered else "in no consistent state)"))
                        r.cause = "goal_unconfirmed"
                        break
                    r.replans += 1
                    self.emit("replan", count=r.replans, budget=c.replans, reason=f"the goal is not seen: {what}")
                    state, self._alternatives = offered[0].atoms, [o.atoms for o in offered[1:]]
                    self._state, plan = state, None
                if plan is None:
                    plan, state = self.plan_or_repair(state)
                    if plan is None:
                        unmet = " ".join(str(g) for g in self.goal if not g.holds(state))
                        r.reason = (f"no plan from the grounded state{f' after {r.actions} actions' if r.actions else ''}"
                                    f" to {unmet}")
                        r.cause = "no_plan"
                        break
                action, rest = plan[0], plan[1:]
                if self.inspect(action):                       # doubt that matters, seen again
                    state = self._state
                    if holds(self.goal, state):
                        continue                               # stop there, once the goal is seen
                    if not self._reaches_goal(state, plan):
                        plan = None
                        if not self._replan(f"an inspection: the plan from {action} no longer reaches the goal"):
                            break
                        continue
                self.emit("action", step=r.actions + 1, action=str(action), remaining=[str(a) for a in rest])
                t = time.perf_counter()
                outcome: Outcome = self.executor.execute(self.world, action, tuple(rest), self.references)
                seconds = time.perf_counter() - t
                r.seconds["execute"] += seconds
                r.actions += 1
                self._inspected = 0
                self.emit("outcome", step=r.actions, action=str(action), completed=outcome.completed,
                          cause=outcome.cause, message=outcome.message, keypoints=outcome.keypoints,
                          seconds=round(seconds, 3), sim_seconds=round(outcome.sim_seconds, 3))
                if self.belief is not None:
                    t = time.perf_counter()
                    self.emit("prediction", **self.belief.predict(action, outcome.completed))
                    r.seconds["monitor"] += time.perf_counter() - t
                after = self.ground()
                effects, go_on = self.monitor(state, action, after, rest)
                r.steps_done += effects
                if effects and r.steps_done == c.disturb_after and not r.disturbed:
                    self.disturb()
                    state, after = after, self.ground()
                    _, go_on = self.monitor(state, None, after, rest)
                state = after
                if holds(self.goal, state):
                    continue                                   # stop there, once the goal is seen
                if go_on:
                    plan = rest
                    continue
                why = (f"{action} failed ({outcome.cause}: {outcome.message})" if not outcome.completed
                       else f"{action}: the observed state is not what the plan expected")
                if r.replans >= c.replans:
                    r.reason = f"replanning budget ({c.replans}) spent; last: {why}"
                    r.cause = "replans_exhausted"
                    break
                r.replans += 1
                self.emit("replan", count=r.replans, budget=c.replans, reason=why)
                if self.inspect(action):
                    state = self._state
                plan = None
        finally:
            from sim.predicates import true_atoms
            with self.world.privileged("scorer"):
                truth = true_atoms(self.world.snapshot())
            r.achieved = holds(self.goal, truth)
            r.false_success = r.believed and not r.achieved
            r.success = r.believed and r.achieved
            if r.false_success:
                missing = [str(g) for g in self.goal if not g.holds(truth)]
                r.reason, r.cause = f"false success: the simulator says {' '.join(missing)} does not hold", "false_success"
            r.sim_seconds = self.world.time - sim_start
            r.truth_reads = dict(sorted(self.world.privileged_uses.items()))
            r.wall_seconds += time.perf_counter() - t_start
            self.emit("end", **{k: v for k, v in r.to_dict().items() if k != "plans"})
        return r

"""The planner's front door: configure a search, run it on a problem, get typed actions back."""
from __future__ import annotations

import enum
import time
from dataclasses import dataclass, field

from . import heuristics as H
from .instantiate import Unsolvable, instantiate
from .pddl import Domain, PDDLError, Problem, parse_domain, parse_problem
from .search import Limits, LimitReached, SearchStats, eager_search, lazy_greedy_search
from .symbols import Action

SEARCHES = ("lazy_greedy", "eager_greedy", "astar", "wastar")


@dataclass(frozen=True)
class SearchConfig:
    """Which search engine and heuristics; ``ALIASES`` names common configurations."""

    search: str = "lazy_greedy"
    heuristics: tuple[str, ...] = ("ff", "landmark")
    preferred: bool = True
    boost: int = 1000
    weight: float = 5.0
    preferred_from: tuple[str, ...] | None = None   # heuristics whose preferred operators count
                                                     # (None: every one that has them)
    unit_costs: bool = False   # search and heuristics count steps, not costs (Fast Downward's
                               # cost_type=one); the reported cost is the plan's real cost

    def __post_init__(self) -> None:
        if self.search not in SEARCHES:
            raise ValueError(f"unknown search '{self.search}' (choose from {', '.join(SEARCHES)})")
        if not self.heuristics:
            raise ValueError("at least one heuristic is needed")
        for h in self.heuristics:
            if h not in H.HEURISTICS:
                raise ValueError(f"unknown heuristic '{h}' (choose from {', '.join(H.HEURISTICS)})")
        if self.search != "lazy_greedy" and len(self.heuristics) != 1:
            raise ValueError(f"search '{self.search}' takes exactly one heuristic")
        if self.weight < 1:
            raise ValueError("weight must be >= 1")
        if self.preferred_from is not None and not set(self.preferred_from) <= set(self.heuristics):
            raise ValueError(f"preferred_from {self.preferred_from} names a heuristic not in {self.heuristics}")


ALIASES: dict[str, SearchConfig] = {
    # as Fast Downward's lama-first: preferred operators from h^FF only (landmark_sum(pref=false))
    "lama-first": SearchConfig("lazy_greedy", ("ff", "landmark"), True, preferred_from=("ff",),
                               unit_costs=True),
    "lazy-ff": SearchConfig("lazy_greedy", ("ff",), True),
    "eager-ff": SearchConfig("eager_greedy", ("ff",), False),
    "optimal": SearchConfig("astar", ("lmcut",), False),
    "astar-lmcut": SearchConfig("astar", ("lmcut",), False),
    "astar-hmax": SearchConfig("astar", ("hmax",), False),
    "bfs": SearchConfig("astar", ("blind",), False),
    "wastar-ff": SearchConfig("wastar", ("ff",), False, weight=5.0),
}


class Status(enum.Enum):
    """Outcome of a planner run; ``exit_code`` follows Fast Downward's convention."""

    SOLVED = 0
    UNSOLVABLE = 11
    INCOMPLETE = 12      # search space exhausted by an incomplete search
    MEMORY_LIMIT = 22
    TIME_LIMIT = 23
    BAD_INPUT = 31

    @property
    def exit_code(self) -> int:
        return self.value


@dataclass
class PlanResult:
    status: Status
    plan: list[Action] = field(default_factory=list)
    cost: int | None = None
    stats: SearchStats = field(default_factory=SearchStats)
    times: dict[str, float] = field(default_factory=dict)   # phase -> seconds
    task_size: dict[str, int] = field(default_factory=dict)  # atoms, operators
    message: str = ""

    @property
    def solved(self) -> bool:
        return self.status is Status.SOLVED

    def plan_text(self) -> str:
        lines = [str(a) for a in self.plan]
        unit = self.cost == len(self.plan)
        lines.append(f"; cost = {self.cost} ({'unit cost' if unit else 'general cost'})")
        return "\n".join(lines) + "\n"


DEFAULT_HEURISTIC = {"lazy_greedy": "ff", "eager_greedy": "ff", "astar": "lmcut", "wastar": "ff"}


def resolve_config(alias: str | None = None, search: str | None = None,
                   heuristic: str | tuple[str, ...] | list[str] | None = None,
                   preferred: bool | None = None, weight: float | None = None,
                   boost: int | None = None) -> SearchConfig:
    """A configuration from an alias and/or explicit fields (explicit fields win).

    With neither an alias nor a search nor a heuristic, this is ``lama-first``.
    """
    if alias is not None and alias not in ALIASES:
        raise ValueError(f"unknown alias '{alias}' (choose from {', '.join(ALIASES)})")
    if alias is None and search is None and heuristic is None:
        alias = "lama-first"
    if alias is not None:
        base = ALIASES[alias]
    else:
        kind = search or "lazy_greedy"
        if kind not in SEARCHES:
            raise ValueError(f"unknown search '{kind}' (choose from {', '.join(SEARCHES)})")
        base = SearchConfig(kind, (DEFAULT_HEURISTIC[kind],), kind == "lazy_greedy")
    hs = base.heuristics
    if heuristic is not None:
        hs = tuple(x.strip() for x in heuristic.split(",")) if isinstance(heuristic, str) else tuple(heuristic)
    pref_from = base.preferred_from if hs == base.heuristics else None
    return SearchConfig(search or base.search, hs, base.preferred if preferred is None else preferred,
                        base.boost if boost is None else boost,
                        base.weight if weight is None else weight, pref_from, base.unit_costs)


def solve(domain: Domain, problem: Problem, config: SearchConfig | None = None, *,
          alias: str | None = None, time_limit: float | None = None,
          memory_limit_mb: float | None = None) -> PlanResult:
    """Ground and search; never raises for unsolvable tasks or limits, see ``PlanResult.status``."""
    config = config or resolve_config(alias)
    limits = Limits(time_limit, memory_limit_mb)
    times: dict[str, float] = {}
    t = time.perf_counter()
    try:
        task = instantiate(domain, problem, limits.check)
    except Unsolvable as e:
        times["instantiate"] = time.perf_counter() - t
        return PlanResult(Status.UNSOLVABLE, times=times, message=str(e))
    except LimitReached as e:
        times["instantiate"] = time.perf_counter() - t
        status = Status.TIME_LIMIT if e.kind == "time" else Status.MEMORY_LIMIT
        return PlanResult(status, times=times, message=f"{e.kind} limit reached while instantiating")
    except MemoryError:
        return PlanResult(Status.MEMORY_LIMIT, times=times, message="out of memory while instantiating")
    except PDDLError as e:   # e.g. an action cost whose function value is missing
        return PlanResult(Status.BAD_INPUT, times=times, message=str(e))
    times["instantiate"] = time.perf_counter() - t
    size = {"atoms": len(task.atoms), "operators": len(task.operators)}
    real = task
    if config.unit_costs and not task.unit_cost:
        task = task.with_unit_costs()
    t = time.perf_counter()
    hs = [H.make(name, task) for name in config.heuristics]
    times["heuristic_setup"] = time.perf_counter() - t
    try:
        if config.search == "lazy_greedy":
            preferring = None if config.preferred_from is None else \
                [h for h, name in zip(hs, config.heuristics) if name in config.preferred_from]
            ops, stats = lazy_greedy_search(task, hs, config.preferred, config.boost, limits, preferring)
        else:
            kind = {"eager_greedy": "greedy", "astar": "astar", "wastar": "wastar"}[config.search]
            ops, stats = eager_search(task, hs[0], kind, config.weight, limits)
    except LimitReached as e:
        times["search"] = time.perf_counter() - t
        status = Status.TIME_LIMIT if e.kind == "time" else Status.MEMORY_LIMIT
        return PlanResult(status, stats=e.stats or SearchStats(), times=times, task_size=size,
                          message=f"{e.kind} limit reached")
    except MemoryError:
        return PlanResult(Status.MEMORY_LIMIT, times=times, task_size=size, message="out of memory")
    times["search"] = stats.search_time
    if ops is None:
        return PlanResult(Status.UNSOLVABLE, stats=stats, times=times, task_size=size,
                          message="search space exhausted: no plan exists")
    plan = [real.operators[o].action() for o in ops]
    cost = sum(real.operators[o].cost for o in ops)
    return PlanResult(Status.SOLVED, plan, cost, stats, times, size)


def solve_files(domain_file: str, problem_file: str, config: SearchConfig | None = None,
                **kwargs) -> PlanResult:
    """Parse a domain and a problem file, then `solve`. Bad input raises `PDDLError`."""
    t = time.perf_counter()
    domain = parse_domain(domain_file)
    problem = parse_problem(problem_file, domain)
    parse_time = time.perf_counter() - t
    result = solve(domain, problem, config, **kwargs)
    result.times = {"parse": parse_time, **result.times}
    return result

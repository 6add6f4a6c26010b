"""planner: PDDL in, plans out. A classical planner in the spirit of Fast Downward.

    from planner import load_domain, make_problem, solve, Atom
    domain = load_domain("tabletop")
    problem = make_problem(domain, {"a": "block", "b": "block"},
                           init=[Atom("free"), Atom("ground", "a"), ...],
                           goal=[Atom("on", "a", "b")])
    result = solve(domain, problem)            # lama-first by default
    result.plan                                # [Action(pick a), Action(put-on a b)]
"""
from .api import ALIASES, PlanResult, SearchConfig, Status, resolve_config, solve, solve_files
from .pddl import Domain, PDDLError, Problem, load_domain, make_problem, parse_domain, parse_problem
from .symbols import Action, Atom, Literal


def __getattr__(name: str):
    # the validator is imported on first use, so that `python -m planner.validate` runs cleanly
    if name in ("validate", "validate_files", "Validation", "apply_action", "action_effects",
                "action_preconditions", "NotApplicable"):
        import importlib
        return getattr(importlib.import_module(".validator", __name__), name)
    raise AttributeError(f"module 'planner' has no attribute {name!r}")

__all__ = [
    "Atom", "Action", "Literal", "Domain", "Problem", "PDDLError", "load_domain", "make_problem",
    "parse_domain", "parse_problem", "solve", "solve_files", "SearchConfig", "resolve_config",
    "ALIASES", "PlanResult", "Status", "validate", "validate_files", "Validation", "apply_action",
    "action_effects", "action_preconditions", "NotApplicable",
]

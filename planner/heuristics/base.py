"""The heuristic interface the search engines call."""
from __future__ import annotations

from time import perf_counter

from ..task import Task

COMPILE_AFTER_S = 0.3   # heuristic time after which numba kernels take over


class Heuristic:
    """Estimate of the cost from a state to the goal.

    ``evaluate(state, atoms, applicable)`` returns ``(h, preferred)``: ``h`` is an int, or None
    when the state provably cannot reach the goal; ``preferred`` lists operators (ids, a subset
    of ``applicable``) the heuristic recommends, empty when it has none or ``applicable`` is None.
    Path-dependent heuristics also get ``notify(parent, op, child)`` for every transition the
    search follows, before the child is evaluated.
    """

    name = "heuristic"
    admissible = False
    path_dependent = False
    has_preferred = False

    def __init__(self, task: Task) -> None:
        self.task = task

    def evaluate(self, state: int, atoms: list[int], applicable: list[int] | None = None
                 ) -> tuple[int | None, list[int]]:
        raise NotImplementedError

    def notify(self, parent: int | None, op: int | None, child: int) -> None:
        """A transition parent --op--> child was followed (parent None: the initial state)."""


class CompiledAfterWarmUp(Heuristic):
    """A heuristic evaluated in Python until it pays to compile, then by numba kernels.

    The first `COMPILE_AFTER_S` seconds of evaluation run in Python; then ``_kernels()`` (from
    `compiled`) takes over: numba's import and cache load cost about 0.5 s, more than a small
    task's whole search. The kernels compute exactly what the Python code computes, so the
    switch changes the speed, never the search. ``compiled``: True to use the kernels from the
    start, False never (None: switch by time as above). Subclasses evaluate with
    ``self.kernels`` when it is set, else in Python bracketed by ``t0 = perf_counter()`` and
    ``self._timed(t0)``.
    """

    def __init__(self, task: Task, compiled: bool | None = None) -> None:
        super().__init__(task)
        self.kernels = None
        self._python_s = 0.0
        self._auto = compiled is None
        self._want = compiled

    def _kernels(self):
        raise NotImplementedError

    def _compile(self) -> None:
        self._auto = False
        try:
            self.kernels = self._kernels()
        except ImportError:   # numba missing: stay in Python
            self.kernels = None

    def _timed(self, t0: float) -> None:
        if self._auto:
            self._python_s += perf_counter() - t0
            if self._python_s > COMPILE_AFTER_S:
                self._compile()

"""When Python hands hot loops to the numba kernels of `planner.kernels`.

Numba's import and loading the cached machine code cost about half a second: more than a small
task's whole search. So every hot loop (the successor generator, the relaxation heuristics,
LM-cut) starts in Python and counts the time it spends; once that passes `COMPILE_AFTER_S` the
kernels take over. The kernels compute exactly what the Python code computes (same orders, same
tie-breaking; `tests/planner/test_compiled.py`), so the switch changes speed, never results.
"""
from __future__ import annotations

from time import perf_counter

COMPILE_AFTER_S = 0.3   # Python time after which the kernels take over


class WarmUp:
    """Mixin: ``self.kernels`` is None while in Python, then the object ``_kernels()`` builds.

    ``compiled``: True to use the kernels from the start, False never, None to switch after
    `COMPILE_AFTER_S` of Python time. Callers bracket Python work with ``t0 = perf_counter()``
    and ``self._timed(t0)``; without numba installed everything stays in Python.
    """

    kernels = None

    def _init_warmup(self, compiled: bool | None) -> None:
        self.kernels = None
        self._python_s = 0.0
        self._auto = compiled is None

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


__all__ = ["COMPILE_AFTER_S", "WarmUp"]

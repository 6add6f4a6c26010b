"""IPC-style benchmark domains (blocksworld, gripper, logistics, miconic, rovers-lite, ferry)
in ``planner/ipc/domains`` with seeded generators of solvable instances in
``planner.ipc.generate`` (``generate``, ``domain_path``, ``GENERATORS``)."""
from __future__ import annotations

import importlib.util
from pathlib import Path


def fast_downward_script() -> Path:
    """The Fast Downward driver shipped in the ``up-fast-downward`` wheel (a benchmark extra),
    run as ``python fast-downward.py [--plan-file P --sas-file S] --alias lama-first D P``."""
    spec = importlib.util.find_spec("up_fast_downward")
    if spec is None or not spec.submodule_search_locations:
        raise FileNotFoundError("Fast Downward not found: install the benchmark extra "
                                "'up-fast-downward' (pip install -e .[bench])")
    script = Path(list(spec.submodule_search_locations)[0]) / "downward" / "fast-downward.py"
    if not script.is_file():
        raise FileNotFoundError(f"Fast Downward driver missing: {script}")
    return script

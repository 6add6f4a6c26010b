"""Fixtures shared by the suites: a tiny generated dataset and the benchmark scripts as modules."""
import importlib.util
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def tiny_demos(tmp_path_factory) -> Path:
    """pick_and_lift, 2 training + 1 test episode at 32 px, keypoint observations only (read it, never write to it)."""
    from sim.generate import main as generate
    out = tmp_path_factory.mktemp("tiny-demos") / "demos"
    assert generate(["--tasks", "pick_and_lift", "--episodes", "2", "--test-episodes", "1", "--samples", "0",
                     "--size", "32", "--no-progress", "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def one_thread():
    """Small models on shared cores: one intra-op thread (oversubscribed, their steps run 20x slower)."""
    import torch
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="session")
def load_script():
    """benchmarks/NAME.py as a module."""
    def load(name: str):
        spec = importlib.util.spec_from_file_location(name, ROOT / "benchmarks" / f"{name}.py")
        module = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = module        # dataclasses look their module up
        spec.loader.exec_module(module)
        return module
    return load

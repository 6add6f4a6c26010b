"""Fixtures of the policy suite."""
import pytest


@pytest.fixture(autouse=True, scope="module")
def _one_thread(one_thread):
    """Tiny models on a shared CPU: the policy suite runs on one intra-op thread."""

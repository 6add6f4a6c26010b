"""Safetensors checkpoint files, written atomically and read with errors that name the file: the
one place the grounders, the policy and its fine stage keep their weights (no pickles; configs and
training state as JSON strings in the metadata)."""
from __future__ import annotations

import os
import tempfile
from contextlib import contextmanager
from pathlib import Path

from sim.dataset import DatasetError


@contextmanager
def atomic(path: str | Path, suffix: str = ""):
    """Yield a temporary path beside `path`; it replaces `path` when the block completes (and is
    removed when it fails), so nothing half-written ever stands at `path`."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=suffix)
    os.close(fd)
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def write(path: str | Path, state: dict, metadata: dict[str, str]) -> None:
    """Write tensors `state` with `metadata` to `path` atomically."""
    from safetensors.torch import save
    data = save({k: v.detach().cpu().contiguous() for k, v in state.items()}, metadata=metadata)
    with atomic(path) as tmp, open(tmp, "wb") as f:
        f.write(data)


def read(path: str | Path, device: str = "cpu", what: str = "checkpoint") -> tuple[dict, dict[str, str]]:
    """(tensors, metadata) of a safetensors file; DatasetError naming it when it is missing
    ("no such `what`") or unreadable."""
    from safetensors import safe_open
    from safetensors.torch import load_file
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: no such {what}")
    try:
        with safe_open(str(path), "pt") as f:
            meta = f.metadata() or {}
        state = load_file(str(path), device=device)
    except Exception as err:  # safetensors raises its own error types for damaged files
        raise DatasetError(f"{path}: not a readable safetensors checkpoint: {err}") from None
    return state, meta

"""Atomic writes: nothing half-written ever stands at a path, whatever kills the process."""
from __future__ import annotations

import json
import os
import tempfile
from contextlib import contextmanager
from pathlib import Path


@contextmanager
def atomic(path: str | Path, suffix: str = ""):
    """Yield a temporary path beside `path`; it replaces `path` when the block completes (and is
    removed when it fails). Files get the usual permissions (0o666 less the umask)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=suffix)
    os.close(fd)
    try:
        yield tmp
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def atomic_write_text(path: str | Path, text: str) -> None:
    with atomic(path) as tmp, open(tmp, "w") as f:
        f.write(text)


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    with atomic(path) as tmp, open(tmp, "wb") as f:
        f.write(data)


def atomic_write_json(path: str | Path, data, indent: int = 1, sort_keys: bool = True) -> None:
    atomic_write_text(path, json.dumps(data, indent=indent, sort_keys=sort_keys))


def atomic_npy(path: str | Path, array) -> None:
    import numpy as np
    with atomic(path, ".npy") as tmp:
        np.save(tmp, array)


def atomic_torch_save(obj, path: str | Path) -> None:
    """torch.save atomically (optimizer state and RNG only: weights are safetensors)."""
    import torch
    with atomic(path) as tmp:
        torch.save(obj, tmp)


def read_json(path: str | Path, error: type[Exception] = ValueError):
    """The JSON value in the file at `path`; `error` naming the file when it is not valid JSON."""
    try:
        return json.loads(Path(path).read_text())
    except json.JSONDecodeError as err:
        raise error(f"{path}: not valid JSON: {err}") from None

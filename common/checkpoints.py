"""Safetensors checkpoints and the card beside each: the one place the grounders, the parts heads, the
policy and its fine stage keep their weights (no pickles; configs and training state as JSON strings
in the metadata).

A checkpoint NAME.safetensors has its card NAME.json beside it (`x.head.safetensors` -> `x.head.json`):
a JSON object saying what the weights are (config, data, command, metrics) and the full sha256 of the
file. `read` checks the file against its card before handing the weights out, so a file with flipped
bytes, a truncated file, a foreign file or a broken card is a `CheckpointError`, one line starting with
the file's path. A checkpoint without a card (a training run's) loads with an `UnverifiedCheckpoint`
warning, as does one whose card records no sha256.
"""
from __future__ import annotations

import hashlib
import json
import os
import time
import warnings
from pathlib import Path

from common.files import atomic, atomic_write_text

__all__ = ["CheckpointError", "UnverifiedCheckpoint", "atomic", "sha256_file", "card_path", "read_card",
           "write_card", "write", "read", "verify"]


class CheckpointError(ValueError):
    """A checkpoint or its card that cannot be used; the message is one line starting with the file's path."""

    def __init__(self, message: str):
        super().__init__(" ".join(str(message).split()))


class UnverifiedCheckpoint(UserWarning):
    """Weights loaded without a sha256 to check them against (no card, or a card without one)."""


_HASHES: dict[tuple, str] = {}     # (path, device, inode, size, mtime) -> sha256: each file version hashed once
_HASHES_KEPT = 64
_SETTLED_SECONDS = 2.0             # a file changed this recently is hashed again: its mtime may not tell a second change


def sha256_file(path: str | Path) -> str:
    """The full sha256 (64 hex digits) of the file at `path`."""
    path = Path(path)
    st = os.stat(path)
    key = (str(path.resolve()), st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns)
    digest = _HASHES.get(key)
    if digest is None:
        h = hashlib.sha256()
        with open(path, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
        digest = h.hexdigest()
        if time.time() - st.st_mtime > _SETTLED_SECONDS:
            if len(_HASHES) >= _HASHES_KEPT:
                _HASHES.pop(next(iter(_HASHES)))
            _HASHES[key] = digest
    return digest


def card_path(checkpoint: str | Path) -> Path:
    """NAME.json beside NAME.safetensors (only the last suffix goes: `x.head.safetensors` -> `x.head.json`)."""
    return Path(checkpoint).with_suffix(".json")


def read_card(checkpoint: str | Path) -> dict | None:
    """The card of `checkpoint` as a dict, None when it has none; CheckpointError naming the card when it
    is not a JSON object."""
    card = card_path(checkpoint)
    if not card.is_file():
        return None
    try:
        data = json.loads(card.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise CheckpointError(f"{card}: not a readable card of {checkpoint} ({err})") from None
    if not isinstance(data, dict):
        raise CheckpointError(f"{card}: not a card of {checkpoint} (a JSON {type(data).__name__}, "
                              "expected an object)")
    return data


def write_card(checkpoint: str | Path, card: dict) -> dict:
    """Write `card` beside `checkpoint` (atomically, indent=1, keys in the order given) with "sha256" set
    to the checkpoint file's full sha256; returns the card written."""
    card = {**card, "sha256": sha256_file(checkpoint)}
    atomic_write_text(card_path(checkpoint), json.dumps(card, indent=1, default=float) + "\n")
    return card


def write(path: str | Path, state: dict, metadata: dict[str, str], card: dict | None = None) -> None:
    """Write tensors `state` with `metadata` (str -> str) to `path` atomically; with `card`, write it
    beside (`write_card`) with the new file's sha256. Without, a card already beside `path` stays as it
    is (and `read` refuses it when it records the sha256 of an earlier file)."""
    from safetensors.torch import save
    data = save({k: v.detach().cpu().contiguous() for k, v in state.items()}, metadata=metadata)
    with atomic(path) as tmp, open(tmp, "wb") as f:
        f.write(data)
    if card is not None:
        write_card(path, card)


def verify(path: str | Path, what: str = "checkpoint") -> str:
    """The sha256 of the file at `path`, checked against its card's "sha256". CheckpointError when the
    file is missing, the card unreadable or the hashes differ; an UnverifiedCheckpoint warning when there
    is no card or it records no sha256."""
    return _verify(Path(path), what, stacklevel=3)


def _verify(path: Path, what: str, stacklevel: int) -> str:
    if not path.is_file():
        raise CheckpointError(f"{path}: no such {what}")
    digest = sha256_file(path)
    card = card_path(path)
    data = read_card(path)
    if data is None:
        warnings.warn(f"{path}: no card ({card}): loading unverified weights", UnverifiedCheckpoint,
                      stacklevel=stacklevel)
        return digest
    expected = data.get("sha256")
    if expected is None:
        warnings.warn(f"{path}: its card {card} records no sha256: loading unverified weights",
                      UnverifiedCheckpoint, stacklevel=stacklevel)
        return digest
    if not isinstance(expected, str) or len(expected) != 64 or set(expected.lower()) - set("0123456789abcdef"):
        raise CheckpointError(f"{card}: sha256 {expected!r} of {path} is not 64 hex digits")
    if expected.lower() != digest:
        raise CheckpointError(f"{path}: sha256 {digest[:8]}... does not match its card {card} ({expected[:8]}...): "
                              "the file is corrupted or the card belongs to another checkpoint")
    return digest


def read(path: str | Path, device: str = "cpu", what: str = "checkpoint",
         expect_format: str | None = None) -> tuple[dict, dict[str, str]]:
    """(tensors, metadata) of the safetensors file at `path`, checked against its card (`verify`).
    CheckpointError naming the file when it is missing ("no such `what`"), unreadable or truncated,
    of another format than `expect_format` (metadata "format", when given) or not the file its card
    describes."""
    from safetensors import safe_open
    from safetensors.torch import load_file
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such {what}")
    try:
        with safe_open(str(path), "pt") as f:
            meta = dict(f.metadata() or {})
        state = load_file(str(path), device=device)
    except Exception as err:  # safetensors raises its own error types (and OSError, ValueError) for damaged files
        raise CheckpointError(f"{path}: not a readable safetensors {what} ({type(err).__name__}: {err})") from None
    if expect_format is not None and meta.get("format") != expect_format:
        raise CheckpointError(f"{path}: not a {what} (format {meta.get('format')!r}, expected {expect_format!r})")
    _verify(path, what, stacklevel=3)
    return state, meta

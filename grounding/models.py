"""The grounders' checkpoints: building a model by name and its weights' save and load (safetensors with a card)."""
from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

from common.checkpoints import CheckpointError


def save_checkpoint(path: Path, model, model_name: str, extra: dict | None = None) -> None:
    from common import checkpoints
    checkpoints.write(path, model.state_dict(), {"format": "tampil-grounder", "model": model_name,
                                                "config": json.dumps(asdict(model.config)), "extra": json.dumps(extra or {})})


def load_checkpoint(path: str | Path, device: str = "cpu"):
    """(model, metadata extra) from a checkpoint; CheckpointError naming the file when it is not one."""
    from common import checkpoints
    state, meta = checkpoints.read(path, device)
    if meta.get("format") != "tampil-grounder":
        raise CheckpointError(f"{path}: not a tampil grounder checkpoint (metadata {sorted(meta)})")
    try:
        config = json.loads(meta["config"])
        config.setdefault("locate_stride", 4)     # checkpoints from before the field located at S/4
        model = build_model(meta["model"], config)
    except (KeyError, TypeError, ValueError) as err:
        raise CheckpointError(f"{path}: its metadata do not make a grounder ({type(err).__name__}: {err})") from None
    try:
        model.load_state_dict(state)
    except RuntimeError as err:
        raise CheckpointError(f"{path}: weights do not fit the {meta['model']} model of its config: {err}") from None
    return model.to(device).eval(), json.loads(meta.get("extra", "{}"))


def model_classes() -> dict:
    from grounding.ootamp import OOTAMP, OOTAMPConfig
    from grounding.pertamp import PerTAMP, PerTAMPConfig
    return {"ootamp": (OOTAMP, OOTAMPConfig), "pertamp": (PerTAMP, PerTAMPConfig)}


def build_model(name: str, config: dict | None = None):
    models = model_classes()
    if name not in models:
        raise ValueError(f"unknown model {name!r}; models: {', '.join(models)}")
    cls, cfg = models[name]
    config = dict(config or {})
    if "cameras" in config:
        config["cameras"] = tuple(config["cameras"])
    return cls(cfg(**config))


def model_name(model) -> str:
    """The checkpoint name of a model instance ("ootamp", "pertamp")."""
    return next(n for n, (cls, _) in model_classes().items() if isinstance(model, cls))

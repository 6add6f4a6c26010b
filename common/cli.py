"""Command-line flags derived from a typed config dataclass, so that a default lives once, in the config.

    add_config_flags(ap, ExecutorConfig, {"look_again": "re-predictions of a far keypoint on the way", ...})
    values = config_flags(args, ExecutorConfig, names=...)      # {field: value} as given

A field's flag follows its default: a number `--field-name N`; a True bool `--no-field-name`, a False
one `--field-name`; a tuple of names (or None: every one) `--field-name A,B|all|none`.
"""
from __future__ import annotations

import argparse
import dataclasses


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def _names(text: str) -> tuple[str, ...] | None:
    if text == "all":
        return None
    return tuple(a for a in (s.strip() for s in text.split(",")) if a and a != "none")


def add_config_flags(ap: argparse.ArgumentParser, cls, helps: dict[str, str]) -> None:
    """A flag for each field of dataclass `cls` named in `helps` (field -> what it does)."""
    defaults = {f.name: f.default for f in dataclasses.fields(cls)}
    for name, what in helps.items():
        default, source = defaults[name], f"{cls.__name__}.{name}"
        if isinstance(default, bool):
            ap.add_argument(_flag(("no_" if default else "") + name), dest=name, action="store_false" if default else "store_true",
                            help=f"{what} ({source}, default {'on' if default else 'off'})")
        elif isinstance(default, (int, float)):
            ap.add_argument(_flag(name), type=type(default), default=default, metavar="N",
                            help=f"{what} ({source}, default {default})")
        elif default is None or isinstance(default, tuple):
            shown = "all" if default is None else ",".join(default) or "none"
            ap.add_argument(_flag(name), type=_names, default=default, metavar="A,B|all|none",
                            help=f"{what} ({source}, default {shown}; all: every one; none: no one)")
        else:
            raise TypeError(f"{source}: no flag for a default of type {type(default).__name__}")


def config_flags(args: argparse.Namespace, cls, names) -> dict:
    """{field: value} of the flags `add_config_flags` made for `names`, only those that differ from `cls`'s
    defaults (so a run records what was asked, and a default that changes later does not look asked)."""
    defaults = {f.name: f.default for f in dataclasses.fields(cls)}
    return {n: getattr(args, n) for n in names if getattr(args, n) != defaults[n]}


def command_parser(doc: str, prog: str | None = None, epilog: int | None = None) -> argparse.ArgumentParser:
    """A command's parser from its module docstring: the first paragraph describes it; with `epilog`
    N, the paragraphs after the first N follow the flags, as written."""
    parts = doc.split("\n\n", epilog or 1)
    return argparse.ArgumentParser(prog=prog, description=parts[0], formatter_class=argparse.RawDescriptionHelpFormatter,
                                   epilog=parts[epilog] if epilog else None)

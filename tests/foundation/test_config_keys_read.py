"""Every config key does something: each field of each section dataclass in edgeagent/config.py is read
somewhere in edgeagent/ outside config.py (an AST walk; an attribute access ``.field_name`` on anything
counts, an approximation that can only miss a dead key whose name another object also uses)."""

from __future__ import annotations

import ast
import dataclasses
import typing
from pathlib import Path

from edgeagent import config

PACKAGE = Path(__file__).resolve().parents[2] / "edgeagent"

#: Keys documented but wired in another branch; each entry names why it may stay unread for now.
NOT_READ_YET: set[str] = set()


def section_keys() -> list[str]:
    """``section.key`` for every field of every section dataclass reachable from :class:`config.Config`."""
    keys = []
    hints = typing.get_type_hints(config.Config)
    for f in dataclasses.fields(config.Config):
        tp = hints[f.name]
        if typing.get_origin(tp) is tuple:
            tp = typing.get_args(tp)[0]
        if dataclasses.is_dataclass(tp):
            keys += [f"{f.name}.{g.name}" for g in dataclasses.fields(tp)]
    return keys


def attributes_read() -> set[str]:
    names: set[str] = set()
    for path in PACKAGE.rglob("*.py"):
        if path == PACKAGE / "config.py":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Load):
                names.add(node.attr)
    return names


def test_every_config_key_is_read_outside_config_py():
    keys = section_keys()
    assert "registration.min_inliers" in keys and "cameras.url" in keys  # the walk reaches the sections
    read = attributes_read()
    dead = [k for k in keys if k.split(".", 1)[1] not in read and k not in NOT_READ_YET]
    assert not dead, f"config keys nothing reads (wire them or refuse them in config.py): {dead}"


def test_the_allow_list_holds_only_keys_still_unread():
    read = attributes_read()
    stale = [k for k in NOT_READ_YET if k.split(".", 1)[1] in read or k not in section_keys()]
    assert not stale, f"read now (or gone): drop them from NOT_READ_YET: {stale}"

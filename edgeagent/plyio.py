"""The one PLY reader: binary little-endian PLY vertices as a numpy structured array (a foundation module).

Every PLY edgeagent reads goes through :func:`read_ply_fields`: the site-cloud exports (x y z, red green
blue, point_source_id, time; ``edgeagent.export``) and the simulator's ground-truth clouds (x y z, nx ny
nz, red green blue; ``edgeagent.sim.cloud``). Each caller names its own error class, so a bad file is an
``ExportError`` to ``edgeagent export`` and a ``SimError`` to the simulator, with the path in the message.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from edgeagent.errors import BadInputError, EdgeAgentError

__all__ = ["read_ply_fields", "read_ply"]

_PLY_TYPES = {"char": "i1", "uchar": "u1", "short": "<i2", "ushort": "<u2", "int": "<i4", "uint": "<u4",
              "float": "<f4", "double": "<f8", "int8": "i1", "uint8": "u1", "int16": "<i2", "uint16": "<u2",
              "int32": "<i4", "uint32": "<u4", "float32": "<f4", "float64": "<f8"}


def read_ply_fields(path: str | os.PathLike, error: type[EdgeAgentError] = BadInputError) -> tuple[np.ndarray, list[str]]:
    """A binary little-endian PLY's vertex records (a numpy structured array, fields named as the
    properties, read-only) and its ``comment`` lines (without the word ``comment``). Anything it cannot
    read (missing file, not a PLY, ASCII or big-endian, list properties on the vertex, fewer vertices than
    the header says) raises ``error`` naming the path. Elements after the vertices (a mesh's faces) are
    not read."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise error(f"{path}: cannot read ({exc.strerror or exc})") from None
    end = data.find(b"end_header\n")
    if not data.startswith(b"ply\n") or end < 0:
        raise error(f"{path}: not a PLY file")
    header = data[:end].decode("utf-8", errors="replace").splitlines()
    if "format binary_little_endian 1.0" not in header:
        raise error(f"{path}: only binary little-endian PLY is supported")
    n, fields, comments, in_vertex = 0, [], [], False
    for line in header:
        words = line.split()
        if not words:
            continue
        if words[0] == "comment":
            comments.append(line[len("comment "):])
        elif words[0] == "element":
            in_vertex = words[1] == "vertex"
            if in_vertex:
                n = int(words[2])
        elif words[0] == "property" and in_vertex:
            if words[1] == "list" or words[1] not in _PLY_TYPES:
                raise error(f"{path}: vertex property {' '.join(words[1:])!r} is not supported")
            fields.append((words[2], _PLY_TYPES[words[1]]))
    try:
        rec = np.frombuffer(data, offset=end + len(b"end_header\n"), count=n, dtype=fields)
    except ValueError:
        raise error(f"{path}: shorter than its header's {n} vertices") from None
    return rec, comments


def read_ply(path: str | os.PathLike, error: type[EdgeAgentError] = BadInputError) -> tuple[np.ndarray, np.ndarray]:
    """``(xyz float32 (N,3), rgb uint8 (N,3))`` of a PLY with x y z and red green blue (or r g b) vertex
    properties, in the file's frame (edgeagent's clouds: the local site frame, metres). ``error`` as in
    :func:`read_ply_fields`, also for a file without those properties."""
    rec, _ = read_ply_fields(path, error)
    names = rec.dtype.names or ()
    colour = ("red", "green", "blue") if "red" in names else ("r", "g", "b")
    missing = [f for f in ("x", "y", "z", *colour) if f not in names]
    if missing:
        raise error(f"{Path(path)}: no vertex property {', '.join(missing)}")
    xyz = np.stack([rec["x"], rec["y"], rec["z"]], axis=1).astype(np.float32, copy=False)
    rgb = np.stack([rec[c] for c in colour], axis=1).astype(np.uint8, copy=False)
    return xyz, rgb

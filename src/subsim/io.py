"""Files subsim writes: atomically (an interrupted run leaves no half-written file), and with one
header, a type and a format version, that every reader checks."""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Mapping
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from .errors import ModelError

__all__ = ["FORMAT_VERSION", "header", "check_header", "atomic_path", "write_json", "write_npz"]

#: Version of the layout of every artefact subsim saves (synthesis results, controllers,
#: relations, DFAs); a reader refuses any other.
FORMAT_VERSION = 1


def header(kind: str) -> dict:
    """The header every saved artefact starts with: ``{"type": "subsim.KIND", "version": N}``.

    Parameters
    ----------
    kind : str
        The artefact's class name, e.g. ``"Relation"``.
    """
    return {"type": f"subsim.{kind}", "version": FORMAT_VERSION}


def check_header(data: Mapping, kind: str, source) -> None:
    """Refuse data whose header is not that of a ``kind`` written in this format version.

    Parameters
    ----------
    data : mapping
        The artefact's metadata, with the keys of :func:`header`.
    kind : str
        The expected type, e.g. ``"SynthesisResult"``.
    source : str or path
        What the data was read from, for the message.

    Raises
    ------
    ModelError
        If the type is missing or another, or the version is another.
    """
    expected = header(kind)
    found = data.get("type") if isinstance(data, Mapping) else None
    if found is None:
        raise ModelError(f"{source} has no subsim format header: it was written by an older subsim (before format "
                         f"version {FORMAT_VERSION}) or by another program; save it again with this one",
                         argument="path")
    if found != expected["type"]:
        raise ModelError(f"{source} holds a {found!r}, not a {expected['type']!r}", argument="path")
    if data.get("version") != FORMAT_VERSION:
        raise ModelError(f"{source} was written in subsim format version {data.get('version')!r}; this subsim "
                         f"reads version {FORMAT_VERSION}", argument="path")


@contextmanager
def atomic_path(path):
    """Yield a temporary path next to ``path``; move it into place only on success.

    Parameters
    ----------
    path : str or Path
        Final destination of the file.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


def write_json(path, data) -> None:
    """Write ``data`` as indented JSON, atomically.

    Parameters
    ----------
    path : str or Path
        Destination.
    data : object
        A JSON-serialisable value.
    """
    with atomic_path(path) as tmp:
        Path(tmp).write_text(json.dumps(data, indent=2) + "\n")


def write_npz(path, **arrays) -> None:
    """Write arrays to a compressed ``.npz`` file, atomically.

    Parameters
    ----------
    path : str or Path
        Destination.
    **arrays : array_like
        The arrays to store, by field name.
    """
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        np.savez_compressed(fh, **arrays)

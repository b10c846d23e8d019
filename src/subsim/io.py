"""Files subsim writes: atomically (an interrupted run leaves no half-written file), and with one
header, a type and a format version, that every reader checks."""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
import zipfile
from collections.abc import Mapping
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from .errors import ModelError

__all__ = ["FORMAT_VERSION", "header", "check_header", "atomic_path", "write_json", "write_npz", "read_npz",
           "file_digest"]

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


#: Floating-point arrays at least this large are stored with their bytes regrouped by position
#: (all first bytes, then all second bytes, ...): values in [0, 1] share their sign and exponent
#: bytes, which then compress to little (a value function's file shrinks about 2.5 times).
SHUFFLE_BYTES = 1 << 20
#: zlib level of the archive: 1 compresses regrouped values almost as well as 6, twice as fast.
COMPRESSION_LEVEL = 1
_SHUFFLED = "__shuffled_"


def write_npz(path, **arrays) -> None:
    """Write arrays to a compressed ``.npz`` file, atomically; :func:`read_npz` reads it back.

    Large floating-point arrays are stored byte-shuffled (:data:`SHUFFLE_BYTES`), losslessly,
    one byte plane at a time (the extra memory is one plane, not a copy of the array).

    Parameters
    ----------
    path : str or Path
        Destination.
    **arrays : array_like
        The arrays to store, by field name.
    """
    with atomic_path(path) as tmp, zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED,
                                                   compresslevel=COMPRESSION_LEVEL) as zf:
        for name, value in arrays.items():
            arr = np.asarray(value)
            if np.issubdtype(arr.dtype, np.floating) and arr.nbytes >= SHUFFLE_BYTES:
                with zf.open(_SHUFFLED + name + ".npy", "w", force_zip64=True) as fh:
                    np.lib.format.write_array_header_2_0(fh, {"descr": "|u1", "fortran_order": False,
                                                              "shape": (arr.itemsize, arr.size)})
                    as_bytes = np.ascontiguousarray(arr).reshape(-1).view(np.uint8).reshape(-1, arr.itemsize)
                    for k in range(arr.itemsize):
                        fh.write(np.ascontiguousarray(as_bytes[:, k]).data)
                layout = {"dtype": arr.dtype.str, "shape": list(arr.shape)}
                _write_member(zf, _SHUFFLED + name + "__layout", np.array(json.dumps(layout)))
            else:
                _write_member(zf, name, arr)


def _write_member(zf: zipfile.ZipFile, name: str, arr: np.ndarray) -> None:
    with zf.open(name + ".npy", "w", force_zip64=True) as fh:
        np.lib.format.write_array(fh, arr, allow_pickle=False)


def read_npz(path) -> dict[str, np.ndarray]:
    """The arrays of a file written by :func:`write_npz` (or by ``numpy.savez``), by field name.

    Parameters
    ----------
    path : str or Path
    """
    with np.load(path, allow_pickle=False) as data:
        raw = {k: data[k] for k in data.files}
    out = {}
    for name, arr in raw.items():
        if name.endswith("__layout") and name.startswith(_SHUFFLED):
            continue
        if name.startswith(_SHUFFLED):
            layout = json.loads(str(raw[name + "__layout"]))
            flat = np.ascontiguousarray(arr.T).reshape(-1).view(np.dtype(layout["dtype"]))
            out[name[len(_SHUFFLED):]] = flat.reshape(layout["shape"])
        else:
            out[name] = arr
    return out


def file_digest(path) -> str:
    """SHA-256 of a file's bytes.

    Parameters
    ----------
    path : str or Path
    """
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()

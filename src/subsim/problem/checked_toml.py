"""A checked reader of TOML tables: typed access to each key, and errors that name the key and its line.

:class:`Table` wraps one table of a file read by :mod:`tomllib`: ``get(key, convert)``
converts a key (a converter raises ``ValueError`` with a message that reads after
"key: "), ``table`` and ``tables`` descend, and ``finish`` refuses every key left unread.
:class:`KeyLines` finds the line of each key in the text, which ``tomllib`` does not keep.
The schema of a problem file is :mod:`subsim.problem.file`'s.
"""

from __future__ import annotations

import difflib

import re
from dataclasses import dataclass

import numpy as np

from ..errors import ProblemFileError
from ..geometry import Box, Region

__all__ = ["KeyLines", "Table", "Source", "expect", "table_of", "string", "name_list", "number", "positive_int",
           "positive_number", "non_negative_int", "boolean", "vector", "int_vector", "box_of", "region_of", "matrix",
           "number_or", "choice"]

_HEADER = re.compile(r"^\s*(\[\[?)\s*([A-Za-z0-9_.\-]+)\s*\]\]?")
_KEY = re.compile(r"^\s*([A-Za-z0-9_\-]+)\s*=")


class KeyLines:
    """Line of each key in the file text (tomllib keeps none).

    A table is addressed by its path: one ``(name, index)`` per level, the index counting
    the ``[[name]]`` tables within the enclosing table (0 for a plain table), so that
    ``[[subsystem.noise]]`` under the second ``[[subsystem]]`` is
    ``(("subsystem", 1), ("noise", 0))``.

    Parameters
    ----------
    text : str
        The file's text.
    """

    def __init__(self, text: str):
        self.keys: dict[tuple, int] = {}
        self.headers: dict[tuple, int] = {}
        latest: dict[tuple, int] = {}
        path: tuple = ()
        for no, line in enumerate(text.splitlines(), start=1):
            m = _HEADER.match(line)
            if m:
                parts = m.group(2).split(".")
                path = ()
                for part in parts[:-1]:
                    path += ((part, latest.get(path + (part,), 0)),)
                key = path + (parts[-1],)
                index = latest.get(key, -1) + 1 if m.group(1) == "[[" else 0
                latest[key] = index
                path += ((parts[-1], index),)
                self.headers.setdefault(path, no)
                continue
            k = _KEY.match(line)
            if k:
                self.keys.setdefault((path, k.group(1)), no)

    def line(self, path: tuple, key: str | None) -> int | None:
        """The line of ``key`` in the table at ``path`` (of the table itself when ``key`` is None or not found).

        Parameters
        ----------
        path : tuple
            The table's path, ``((name, index), ...)``.
        key : str or None

        Returns
        -------
        int or None
            1-based; None where the text has no line for it (a problem built from a dict).
        """
        if key is not None and (path, key) in self.keys:
            return self.keys[(path, key)]
        if key is not None and path + ((key, 0),) in self.headers:  # a sub-table's header
            return self.headers[path + ((key, 0),)]
        while path:
            if path in self.headers:
                return self.headers[path]
            parent, (name, _) = path[:-1], path[-1]
            if (parent, name) in self.keys:  # an inline table: the line of its key
                return self.keys[(parent, name)]
            path = parent
        return None


@dataclass
class Table:
    """One table of the file: typed access to its keys, and an error for every key left unread.

    Attributes
    ----------
    data : dict
        The table as :mod:`tomllib` read it.
    path : tuple
        ``((name, index), ...)`` as in :class:`KeyLines`; ``()`` for the top level.
    labels : tuple of str
        How errors name the table, e.g. ``("subsystem[2]", "noise[1]")``.
    source : Source
        The file the table is in.
    """

    data: dict
    path: tuple
    labels: tuple
    source: "Source"

    def __post_init__(self):
        self.unread = set(self.data)

    def fail(self, key: str | None, message: str):
        """Raise the :class:`~subsim.errors.ProblemFileError` of ``key`` (of the table when None).

        Parameters
        ----------
        key : str or None
        message : str
        """
        dotted = ".".join((*self.labels, key) if key else self.labels)
        raise ProblemFileError(message, path=self.source.path, key=dotted, line=self.source.lines.line(self.path, key))

    def get(self, key: str, convert, *, required: bool = False, default=None):
        """The value of ``key`` converted by ``convert``; its error names the key and its line.

        Parameters
        ----------
        key : str
        convert : callable
            Raises ``ValueError`` with a message that reads after "key: ".
        required : bool, default False
            A missing key is an error.
        default : optional
            The value of a missing key that is not required.
        """
        if key not in self.data:
            if required:
                self.fail(None, f"missing key {key!r}")
            return default
        self.unread.discard(key)
        try:
            return convert(self.data[key])
        except (TypeError, ValueError) as exc:
            if isinstance(exc, ProblemFileError):
                raise
            self.fail(key, str(exc))

    def table(self, key: str, *, required: bool = False) -> "Table":
        """The sub-table ``[key]`` (an empty one if it is missing and not required).

        Parameters
        ----------
        key : str
        required : bool, default False
        """
        child = Table({}, self.path + ((key, 0),), self.labels + (key,), self.source)
        if key not in self.data:
            if required:
                self.fail(None, f"missing table [{'.'.join(child.labels)}]")
            return child
        self.unread.discard(key)
        value = self.data[key]
        if not isinstance(value, dict):
            self.fail(key, f"must be a table [{'.'.join(child.labels)}], got {type(value).__name__}")
        return Table(value, child.path, child.labels, self.source)

    def tables(self, key: str, *, required: bool = False) -> list["Table"]:
        """The array of tables ``[[key]]`` (none if it is missing and not required).

        Parameters
        ----------
        key : str
        required : bool, default False
        """
        if key not in self.data:
            if required:
                self.fail(None, f"missing [[{'.'.join(self.labels + (key,))}]] tables")
            return []
        self.unread.discard(key)
        value = self.data[key]
        if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
            self.fail(key, f"must be [[{'.'.join(self.labels + (key,))}]] tables")
        return [Table(v, self.path + ((key, i),), self.labels + (f"{key}[{i + 1}]",), self.source)
                for i, v in enumerate(value)]

    def finish(self):
        """Refuse the first key left unread (sorted), naming the known keys if the table lists them."""
        if self.unread:
            self._unknown(sorted(self.unread)[0])

    def refuse_unknown(self):
        """Refuse, before any key is read, the first key that is not in ``known`` (sorted).

        A misspelt table (``[[nosie]]``) is then named as what it is, not reported as the
        table it was meant to be missing.
        """
        unknown = sorted(set(self.data) - set(getattr(self, "known", self.data)))
        if unknown:
            self._unknown(unknown[0])

    def _unknown(self, key: str):
        known = getattr(self, "known", None)
        close = difflib.get_close_matches(key, known or [], n=1)
        self.fail(key, "unknown key" + (f" (did you mean {close[0]!r}?)" if close else "")
                  + (f"; known keys: {', '.join(known)}" if known else ""))


@dataclass
class Source:
    """The file a table is in: its path (for the errors) and the lines of its keys.

    Attributes
    ----------
    path : str
    lines : KeyLines
    """

    path: str
    lines: KeyLines


# ---- converters: each raises ValueError with a message that reads after "key: " ----------

def expect(what: str):
    """A converter that refuses every value: "must be ``what``".

    Parameters
    ----------
    what : str
    """
    def fail(v):
        raise ValueError(f"must be {what}, got {v!r}")
    return fail


def table_of(what: str, convert=None):
    """A converter of a table (a dict), then of ``convert`` if given.

    Parameters
    ----------
    what : str
        How the error names what is expected.
    convert : callable, optional
    """
    def check(v):
        if not isinstance(v, dict):
            expect(what)(v)
        return v if convert is None else convert(v)
    return check


def string(v) -> str:
    """A string.

    Parameters
    ----------
    v : object
    """
    if not isinstance(v, str):
        raise ValueError(f"must be a string, got {v!r}")
    return v


def name_list(v) -> list[str]:
    """A list of distinct names.

    Parameters
    ----------
    v : object
    """
    if not isinstance(v, list) or not all(isinstance(s, str) for s in v):
        raise ValueError(f"must be a list of names, got {v!r}")
    if len(set(v)) != len(v):
        raise ValueError(f"names must be distinct, got {v}")
    return list(v)


def number(v) -> float:
    """A finite number (not a boolean).

    Parameters
    ----------
    v : object
    """
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
        raise ValueError(f"must be a finite number, got {v!r}")
    return float(v)


def positive_number(v) -> float:
    """A finite number > 0 (not a boolean).

    Parameters
    ----------
    v : object
    """
    if number(v) <= 0:
        raise ValueError(f"must be a positive number, got {v!r}")
    return float(v)


def positive_int(v) -> int:
    """An integer >= 1.

    Parameters
    ----------
    v : object
    """
    if isinstance(v, bool) or not isinstance(v, int) or v < 1:
        raise ValueError(f"must be a positive integer, got {v!r}")
    return int(v)


def non_negative_int(v) -> int:
    """An integer >= 0.

    Parameters
    ----------
    v : object
    """
    if isinstance(v, bool) or not isinstance(v, int) or v < 0:
        raise ValueError(f"must be a non-negative integer, got {v!r}")
    return int(v)


def boolean(v) -> bool:
    """true or false.

    Parameters
    ----------
    v : object
    """
    if not isinstance(v, bool):
        raise ValueError(f"must be true or false, got {v!r}")
    return v


def vector(length: int | None, what: str = "numbers"):
    """A converter of a list of finite numbers, of ``length`` entries if given.

    Parameters
    ----------
    length : int or None
    what : str, default "numbers"
        What one entry is, for the error.
    """
    def convert(v):
        if not isinstance(v, list):
            raise ValueError(f"must be a list of {what}, got {v!r}")
        out = [number(x) for x in v]
        if length is not None and len(out) != length:
            raise ValueError(f"must have {length} entries (one per {what}), got {len(out)}")
        return out
    return convert


def int_vector(length: int, what: str):
    """A converter of ``length`` positive integers (one integer stands for all of them).

    Parameters
    ----------
    length : int
    what : str
        What one entry is for, for the error.
    """
    def convert(v):
        if isinstance(v, int) and not isinstance(v, bool):
            v = [v] * length
        if not isinstance(v, list) or len(v) != length:
            raise ValueError(f"must be a list of {length} positive integers (one per {what}), got {v!r}")
        return [positive_int(x) for x in v]
    return convert


def box_of(dim: int, what: str):
    """A converter of ``dim`` intervals ``[lo, hi]`` into a :class:`~subsim.Box`.

    Parameters
    ----------
    dim : int
    what : str
        What one interval is for, for the error.
    """
    def convert(v) -> Box:
        if not isinstance(v, list) or len(v) != dim or not all(isinstance(r, list) and len(r) == 2 for r in v):
            raise ValueError(f"must be {dim} intervals [lo, hi] (one per {what}), got {v!r}")
        lo = [number(r[0]) for r in v]
        hi = [number(r[1]) for r in v]
        if any(a >= b for a, b in zip(lo, hi)):
            raise ValueError(f"every interval needs lo < hi, got {v!r}")
        return Box(lo, hi)
    return convert


def region_of(dim: int):
    """A converter of a box, or a list of boxes (a union), into a :class:`~subsim.Region`.

    Parameters
    ----------
    dim : int
        The output dimension.
    """
    box = box_of(dim, "output")

    def convert(v) -> Region:
        # a box is a list of [lo, hi] pairs; a union is a list of such boxes
        if isinstance(v, list) and v and isinstance(v[0], list) and v[0] and isinstance(v[0][0], list):
            return Region([box(b) for b in v])
        return Region([box(v)])
    return convert


def matrix(rows: int, cols: int, what: str):
    """A converter of a ``rows`` x ``cols`` matrix of finite numbers.

    Parameters
    ----------
    rows, cols : int
    what : str
        What the matrix is, for the error.
    """
    def convert(v) -> np.ndarray:
        if not isinstance(v, list) or len(v) != rows or not all(isinstance(r, list) and len(r) == cols for r in v):
            raise ValueError(f"must be a {rows}x{cols} matrix ({what}), got {v!r}")
        return np.array([[number(x) for x in r] for r in v])
    return convert


def number_or(*words):
    """A converter of a finite number or one of ``words``.

    Parameters
    ----------
    *words : str
    """
    def convert(v):
        if isinstance(v, str):
            if v not in words:
                raise ValueError(f"must be a number or one of {list(words)}, got {v!r}")
            return v
        return number(v)
    return convert


def choice(*words):
    """A converter of one of ``words``.

    Parameters
    ----------
    *words : str
    """
    def convert(v):
        if v not in words:
            raise ValueError(f"must be one of {list(words)}, got {v!r}")
        return v
    return convert

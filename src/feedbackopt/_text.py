"""Small helpers for the library's messages (counted nouns, short vectors); imports nothing."""

from __future__ import annotations

from typing import Any

import numpy as np


def plural(count: Any, word: str, many: str | None = None) -> str:
    """``"1 step"``, ``"0 steps"``, ``"2 steps"``: a count and its noun.

    Parameters
    ----------
    count : int
        How many.
    word : str
        The noun in the singular.
    many : str, optional
        Its plural (default ``word + "s"``).

    Returns
    -------
    str
    """
    n = int(count)
    return f"{n} {word if n == 1 else (many or word + 's')}"


def short_vector(x: Any, noun: str = "entries", *, shown: int = 3, limit: int = 6) -> str:
    """A vector for a message: all of it up to ``limit`` entries, else its size and first few.

    Parameters
    ----------
    x : array_like
        The vector.
    noun : str
        What its entries are, in the plural (``"inputs"``).
    shown : int
        Entries listed when it is longer than ``limit``.
    limit : int
        Longest vector listed in full.

    Returns
    -------
    str
        ``[1. 2.]``, or ``<108 inputs: 1015.9, 20.134, 20.134, ...>``.
    """
    v = np.asarray(x, dtype=np.float64).ravel()
    if v.size <= limit:
        return np.array2string(v, precision=6)
    first = ", ".join(f"{float(e):.6g}" for e in v[:shown])
    return f"<{v.size} {noun}: {first}, ...>"


def entry_names(owner: Any, attr: str, size: int) -> list[str] | None:
    """A plant's names of its inputs or outputs (``plant.input_names``), if it has them.

    Parameters
    ----------
    owner : object
        A plant.
    attr : str
        ``"input_names"`` or ``"output_names"``: a list, or a method returning one.
    size : int
        How many names there must be.

    Returns
    -------
    list of str or None
        None when there are none, of the wrong number, or they cannot be read (names
        are decoration: a plant without them is fine).
    """
    value = getattr(owner, attr, None)
    try:
        names = value() if callable(value) else value
        names = None if names is None else [str(s) for s in names]
    except Exception:  # noqa: BLE001 - names are decoration
        return None
    return names if names is not None and len(names) == size else None

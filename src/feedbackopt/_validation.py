"""Argument checks shared by the public constructors (not used in hot loops)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import InvalidTypeError, NonFiniteError, ShapeError

FloatArray = NDArray[np.float64]


def as_float_array(value: ArrayLike, name: str) -> FloatArray:
    """Convert ``value`` to a float64 array or raise an error naming ``name``."""
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidTypeError(
            f"{name} must be array-like of real numbers, got {type(value).__name__}"
        ) from exc
    return arr


def as_vector(
    value: ArrayLike,
    name: str,
    *,
    size: int | None = None,
    allow_inf: bool = False,
    allow_nan: bool = False,
) -> FloatArray:
    """Return ``value`` as a 1-D float array, checking its size and finiteness."""
    arr = as_float_array(value, name)
    if arr.ndim == 0:
        arr = arr.reshape(1)
    if arr.ndim != 1:
        raise ShapeError(f"{name} must be a 1-D array, got an array of shape {arr.shape}")
    if size is not None and arr.shape[0] != size:
        raise ShapeError(f"{name} must have shape ({size},), got shape {arr.shape}")
    check_finite(arr, name, allow_inf=allow_inf, allow_nan=allow_nan)
    return arr


def as_matrix(
    value: ArrayLike,
    name: str,
    *,
    shape: tuple[int | None, int | None] = (None, None),
) -> FloatArray:
    """Return ``value`` as a finite 2-D float array of the given shape (None: any)."""
    arr = as_float_array(value, name)
    if arr.ndim != 2:
        raise ShapeError(f"{name} must be a 2-D array, got an array of shape {arr.shape}")
    rows, cols = shape
    if (rows is not None and arr.shape[0] != rows) or (cols is not None and arr.shape[1] != cols):
        want = f"({'any' if rows is None else rows}, {'any' if cols is None else cols})"
        raise ShapeError(f"{name} must have shape {want}, got shape {arr.shape}")
    check_finite(arr, name)
    return arr


def _index(idx: Any) -> str:
    """A plain index for a message: ``3`` for a vector, ``(1, 2)`` for a matrix."""
    ints = tuple(int(i) for i in idx)
    return str(ints[0]) if len(ints) == 1 else str(ints)


def check_finite(
    arr: FloatArray, name: str, *, allow_inf: bool = False, allow_nan: bool = False
) -> None:
    """Raise :class:`NonFiniteError` if ``arr`` holds NaN (or inf, unless allowed)."""
    if not allow_nan and np.isnan(arr).any():
        idx = np.argwhere(np.isnan(arr))[0]
        raise NonFiniteError(f"{name} must not contain NaN; found NaN at index {_index(idx)}")
    if not allow_inf and np.isinf(arr).any():
        idx = np.argwhere(np.isinf(arr))[0]
        raise NonFiniteError(f"{name} must be finite; found inf at index {_index(idx)}")


def worst_row(constraint_set: Any, x: FloatArray, *, names: Sequence[str] | None = None,
              noun: str = "input") -> str:
    """The most violated row of a constraint set at ``x``, in words (for error messages).

    Parameters
    ----------
    constraint_set : ConstraintSet
        A :class:`~feedbackopt.Box` or :class:`~feedbackopt.Polyhedron`.
    x : ndarray (dim,)
        A finite point.
    names : sequence of str, optional
        A name per entry of ``x`` (a plant's ``input_names``).
    noun : str
        What an entry of ``x`` is.

    Returns
    -------
    str
        For a row on one entry ``"input 0 (p[0]) = 1015.9 is above its bound 15.9 by
        1000"``; for a row on several ``"row 7 of the set (on input 0 (p[0]) and input 54
        (q[0])) is 1015.9, above its upper bound 15.9 by 1000"``; ``""`` if no row is
        violated.
    """
    values = constraint_set.row_values(x)
    if values.size == 0 or not values.max() > 0:
        return ""
    k = int(np.argmax(values))
    rows, signs = constraint_set.signed_row_map()
    j, upper = int(rows[k]), bool(signs[k] > 0)
    bound = float(constraint_set.upper_rows[j] if upper else constraint_set.lower_rows[j])
    if constraint_set.is_box:
        cols, coefs = np.array([j]), np.array([1.0])
    else:
        m = constraint_set.matrix
        row = (np.asarray(m.getrow(j).toarray()).ravel() if hasattr(m, "tocsr")
               else np.asarray(m[j], dtype=np.float64))
        big = float(np.abs(row).max()) if row.size else 0.0
        cols = np.flatnonzero(np.abs(row) > 1e-12 * big)
        coefs = row[cols]

    def label(i: int) -> str:
        named = names is not None and len(names) == x.shape[0]
        return f"{noun} {i}" + (f" ({names[i]})" if named else "")  # type: ignore[index]

    if cols.size == 1:
        i, a = int(cols[0]), float(coefs[0])
        entry_bound = bound / a
        side = "above" if upper == (a > 0) else "below"
        return (f"{label(i)} = {x[i]:.6g} is {side} its bound {entry_bound:.6g} by "
                f"{abs(x[i] - entry_bound):.4g}")
    on = [label(int(i)) for i in cols[:3]]
    if cols.size > 3:
        on.append(f"{cols.size - 3} more")
    said = ", ".join(on[:-1]) + " and " + on[-1] if len(on) > 1 else on[0]
    value = bound + float(values[k]) if upper else bound - float(values[k])
    return (f"row {j} of the set (on {said}) is {value:.6g}, "
            f"{'above its upper' if upper else 'below its lower'} bound {bound:.6g} by "
            f"{float(values[k]):.4g}")


def check_callable(value: Any, name: str) -> Callable[..., Any]:
    """Raise :class:`InvalidTypeError` unless ``value`` is callable."""
    if not callable(value):
        raise InvalidTypeError(f"{name} must be callable, got {type(value).__name__}")
    return value


def dense_float(value: Any) -> FloatArray:
    """``value`` as a dense float64 array; a ``scipy.sparse`` matrix is densified (not made
    an object array, which ``np.asarray`` would do)."""
    if not isinstance(value, np.ndarray) and hasattr(value, "toarray"):
        value = value.toarray()
    return np.asarray(value, dtype=np.float64)


def matrix_float(value: Any) -> Any:
    """``value`` as a float64 matrix, keeping a ``scipy.sparse`` one sparse (CSR)."""
    if not isinstance(value, np.ndarray) and hasattr(value, "tocsr"):
        return value.tocsr().astype(np.float64)
    return np.asarray(value, dtype=np.float64)


def check_positive(value: Any, name: str, *, allow_zero: bool = False) -> float:
    """Return ``value`` as a float, requiring it to be finite and positive.

    A string is refused even when it reads as a number (``"0.1"``): ``float()`` would
    accept it silently, and a number given as text is a mistake of the caller's.
    """
    if isinstance(value, (str, bytes)):
        raise InvalidTypeError(f"{name} must be a real number, got the string {value!r}"
                               + (" (give the number itself)" if _reads_as_number(value) else ""))
    try:
        x = float(value)
    except (TypeError, ValueError) as exc:
        raise InvalidTypeError(f"{name} must be a real number, got {type(value).__name__}") from exc
    from .errors import InvalidArgumentError

    if not np.isfinite(x) or x < 0 or (x == 0 and not allow_zero):
        want = "a finite number >= 0" if allow_zero else "a finite number > 0"
        raise InvalidArgumentError(f"{name} must be {want}, got {value!r}")
    return x


def _reads_as_number(text: str | bytes) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def check_int(value: Any, name: str, *, minimum: int = 1) -> int:
    """Return ``value`` as an int >= ``minimum``; a float (even 2.0) or a bool is an error.

    Raises
    ------
    InvalidArgumentError
        Naming ``name`` and what was expected.
    """
    from .errors import InvalidArgumentError

    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise InvalidArgumentError(f"{name} must be an int >= {minimum}, got {value!r}")
    return int(value)


def check_spd(matrix: FloatArray, name: str) -> FloatArray:
    """Check that ``matrix`` is symmetric positive definite; return it symmetrized."""
    from .errors import InvalidArgumentError

    if matrix.shape[0] != matrix.shape[1]:
        raise ShapeError(f"{name} must be square, got shape {matrix.shape}")
    if not np.allclose(matrix, matrix.T, rtol=1e-10, atol=1e-12):
        raise InvalidArgumentError(f"{name} must be symmetric")
    sym = 0.5 * (matrix + matrix.T)
    try:
        np.linalg.cholesky(sym)
    except np.linalg.LinAlgError as exc:
        lam = float(np.linalg.eigvalsh(sym).min())
        raise InvalidArgumentError(
            f"{name} must be positive definite; its smallest eigenvalue is {lam:.3g}"
        ) from exc
    return sym

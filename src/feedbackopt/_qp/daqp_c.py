"""DAQP's C workspace, driven without its Python wrapper (part of the QP layer, :mod:`feedbackopt._qp`).

DAQP (Arnström, Bemporad, Axehill, 2022) is a C library; its Python module wraps each
``Model.update`` and ``Model.solve`` in a few microseconds of argument conversion, result
copies and an info dict. At a hundred inputs that is a third of DAQP's own time per step.
Here :class:`Workspace` holds a DAQP workspace of its own, set up by DAQP's C functions
(``setup_daqp_main``, ``daqp_update_ldp``, ``daqp_solve``, all exported by the installed
``daqp`` module), on arrays that this module owns; the compiled step of
:func:`feedbackopt._kernels.lean_ldp_kernel` then calls DAQP from machine code, with no
Python in between.

The C structures (``DAQPProblem``, ``DAQPResult``, the settings) are declared for the
DAQP versions in :data:`TESTED_VERSIONS`. :func:`available` checks, once per process,
the version, the exported functions, that the settings DAQP allocates read back as the
defaults the Python module reports, and that a small QP solved through this workspace gives
the Python module's answer bit for bit; if anything differs, or ``FEEDBACKOPT_DAQP_DIRECT=0``
is set, the callers use ``daqp.Model`` as before (the same solver, the same answers).

This module imports nothing from feedbackopt but :mod:`feedbackopt._kernels` (and :mod:`feedbackopt.errors`).
"""

from __future__ import annotations

import ctypes
import logging
import os
import weakref
from typing import Any

import numpy as np

from .. import _kernels

logger = logging.getLogger(__name__)

__all__ = ["TESTED_VERSIONS", "UPDATE_BOUNDS", "UPDATE_ROWS", "Workspace", "available"]

#: the DAQP releases whose C structures this module declares (others: ``daqp.Model``)
TESTED_VERSIONS = frozenset({"0.11.0"})

_WORK_BYTES = 4096  # DAQP's workspace struct is a few hundred bytes; this is zeroed room for it
_RESULT_WORDS = 8  # DAQPResult: x, lam, fval, soft_slack, exitflag/iter, nodes, 2 times
_EXITFLAG = 8  # DAQPResult.exitflag as the 9th int32 (after 2 pointers and 2 doubles)
_UPDATE_M, _UPDATE_D, _UPDATE_RINV = 2, 8, 1  # DAQP_UPDATE_* masks of daqp_update_ldp
UPDATE_BOUNDS, UPDATE_ROWS = _UPDATE_D, _UPDATE_M  #: the masks for daqp_update_ldp
# settings: 5 doubles (primal, dual, zero, pivot, progress tol), then cycle_tol, iter_limit
_SETTINGS_DOUBLES = ("primal_tol", "dual_tol", "zero_tol", "pivot_tol", "progress_tol")
_SETTINGS_INTS = {"cycle_tol": 40, "iter_limit": 44}

_state: dict[str, Any] = {}


class _Problem(ctypes.Structure):
    """DAQP's ``DAQPProblem`` (types.h): ``min 1/2 x'Hx + f'x``, ``blower <= [x_ms; A x] <= bupper``."""

    _fields_ = [("n", ctypes.c_int), ("m", ctypes.c_int), ("ms", ctypes.c_int),
                ("H", ctypes.c_void_p), ("f", ctypes.c_void_p), ("A", ctypes.c_void_p),
                ("bupper", ctypes.c_void_p), ("blower", ctypes.c_void_p),
                ("sense", ctypes.c_void_p), ("break_points", ctypes.c_void_p),
                ("nh", ctypes.c_int), ("problem_type", ctypes.c_int)]


def _load() -> Any:
    """The installed daqp module's shared library, its functions typed (ctypes)."""
    import daqp

    lib = ctypes.CDLL(daqp.__file__)
    vp, ci = ctypes.c_void_p, ctypes.c_int
    for name, args, res in (("allocate_daqp_settings", [vp], None),
                            ("setup_daqp_main", [vp, vp, vp, ci], ci),
                            ("daqp_update_ldp", [ci, vp, vp], ci),
                            ("daqp_solve", [vp, vp], None),
                            ("free_daqp_workspace", [vp], None),
                            ("free_daqp_ldp", [vp], None)):
        fn = getattr(lib, name)  # AttributeError: not exported
        fn.argtypes, fn.restype = args, res
    return lib


def available() -> bool:
    """Whether :class:`Workspace` may be used in this process (checked once; see the module)."""
    if "ok" not in _state:
        wanted = _direct_wanted()
        _state["ok"] = False
        if wanted and _kernels.available():
            try:
                _state["ok"] = _check()
            except Exception as exc:  # noqa: BLE001 - any failure: daqp.Model is used
                logger.debug("DAQP's C workspace is not used: %s", exc)
    return bool(_state["ok"])


def _direct_wanted() -> bool:
    """``FEEDBACKOPT_DAQP_DIRECT``: unset, 1/true/yes/on (use the C workspace) or 0/false/no/off."""
    raw = os.environ.get("FEEDBACKOPT_DAQP_DIRECT", "1")
    value = raw.strip().lower()
    if value in ("", "1", "true", "yes", "on"):
        return True
    if value in ("0", "false", "no", "off"):
        return False
    from ..errors import InvalidArgumentError

    raise InvalidArgumentError(f"environment variable FEEDBACKOPT_DAQP_DIRECT must be 0 or 1 "
                               f"(or true/false, yes/no, on/off), got {raw!r}")


def _check() -> bool:
    from importlib.metadata import version

    import daqp

    ver = version("daqp")
    if ver not in TESTED_VERSIONS:
        logger.debug("DAQP %s: its C structures are not declared here; using daqp.Model", ver)
        return False
    _state["lib"] = _load()
    _kernels.bind_daqp(daqp.__file__)
    # the settings DAQP allocates must read back as the defaults its Python module reports
    probe = np.zeros(_WORK_BYTES, dtype=np.uint8)
    _state["lib"].allocate_daqp_settings(probe.ctypes.data)
    words = probe.view(np.uint64)
    nonzero = np.flatnonzero(words)
    if nonzero.size != 1:
        return False
    _state["settings_word"] = int(nonzero[0])
    address = int(words[nonzero[0]])
    defaults = daqp.Model().settings
    got = np.ctypeslib.as_array((ctypes.c_double * 5).from_address(address))
    same = all(got[i] == defaults[k] for i, k in enumerate(_SETTINGS_DOUBLES)) and all(
        ctypes.c_int.from_address(address + off).value == defaults[k]
        for k, off in _SETTINGS_INTS.items())
    # (the probe's settings, 136 bytes, stay allocated: freeing them would need DAQP's free
    # of a workspace that was never set up)
    if not same:
        return False
    return _self_test(daqp)


def _self_test(daqp: Any) -> bool:
    """A small QP with active bounds and rows, here and through ``daqp.Model``: the same answer."""
    rng = np.random.default_rng(7)
    n, mr = 6, 8
    h = np.eye(n) + 0.1 * np.ones((n, n))
    a = rng.normal(size=(mr, n))
    hi = np.concatenate((np.full(n, 0.3), rng.uniform(0.05, 0.5, mr)))
    lo = -hi
    f = rng.normal(size=n)
    ws = Workspace(h, f, a, lo, hi, n, {"primal_tol": 1e-10, "dual_tol": 1e-12, "iter_limit": 2000})
    if ws.setup_flag < 0:
        return False
    flag = ws.solve()
    model = daqp.Model()
    model.setup(h, f, a, hi, lo)
    model.settings = {"primal_tol": 1e-10, "dual_tol": 1e-12, "iter_limit": 2000}
    x, _, mflag, info = model.solve()
    return bool(flag == mflag and np.array_equal(ws.x, x) and np.array_equal(ws.lam, info["lam"])
                and np.count_nonzero(ws.lam) > 0)


def _free(lib: Any, work: np.ndarray) -> None:
    lib.free_daqp_workspace(work.ctypes.data)  # the settings too
    lib.free_daqp_ldp(work.ctypes.data)


class Workspace:
    """One DAQP workspace on arrays held here: set up once, then updated in place and solved.

    Parameters
    ----------
    H : ndarray (n, n)
        The Hessian (kept; DAQP factors it at setup).
    f : ndarray (n,) or None
        The linear term (None: the least-distance form, ``f = 0``).
    A : ndarray (m - ms, n)
        The rows below the ``ms`` simple bounds (C-contiguous; may have no rows).
    lower, upper : ndarray (m,)
        Bounds, simple bounds first, held (not copied) when they are C-contiguous float64:
        DAQP reads them again at every :meth:`update_bounds`, so write new bounds into them.
    ms : int
        The number of simple bounds (the first ``ms`` entries of the bounds).
    settings : dict
        ``primal_tol``, ``dual_tol``, ``iter_limit`` (the others keep DAQP's defaults).

    Attributes
    ----------
    setup_flag : int
        DAQP's setup flag (negative: setup failed, e.g. infeasible bounds; do not solve).
    x, lam : ndarray
        Where :meth:`solve` leaves the primal and the dual answer (views of :attr:`xl`,
        ``x`` then ``lam`` in one array).
    """

    def __init__(self, H: np.ndarray, f: np.ndarray | None, A: np.ndarray,  # noqa: N803
                 lower: np.ndarray, upper: np.ndarray, ms: int, settings: dict[str, float]):
        lib = _state["lib"]
        n, m = H.shape[0], lower.size
        self.H = np.ascontiguousarray(H, dtype=np.float64)
        self.f = None if f is None else np.ascontiguousarray(f, dtype=np.float64)
        self.A = np.ascontiguousarray(A, dtype=np.float64)
        self.lower = np.ascontiguousarray(lower, dtype=np.float64)
        self.upper = np.ascontiguousarray(upper, dtype=np.float64)
        self.sense = np.zeros(m, dtype=np.intc)
        self.xl = np.zeros(n + m)
        self.x, self.lam = self.xl[:n], self.xl[n:]
        self.work = np.zeros(_WORK_BYTES, dtype=np.uint8)
        self.result = np.zeros(_RESULT_WORDS, dtype=np.int64)
        self.result[0], self.result[1] = self.x.ctypes.data, self.lam.ctypes.data
        self.result_ints = self.result.view(np.int32)
        self.problem = _Problem(n, m, ms, self.H.ctypes.data,
                                None if self.f is None else self.f.ctypes.data,
                                self.A.ctypes.data if self.A.size else None,
                                self.upper.ctypes.data, self.lower.ctypes.data,
                                self.sense.ctypes.data, None, 0, 0)
        self.work_address = int(self.work.ctypes.data)
        self.problem_address = ctypes.addressof(self.problem)
        self.result_address = int(self.result.ctypes.data)
        lib.allocate_daqp_settings(self.work_address)
        self.settings_address = int(self.work.view(np.uint64)[_state["settings_word"]])
        self.set_settings(settings)
        setup_time = ctypes.c_double()
        self.setup_flag = int(lib.setup_daqp_main(ctypes.byref(self.problem), self.work_address,
                                                  ctypes.byref(setup_time), 0))
        if self.setup_flag >= 0:  # (a failed setup has freed what it allocated)
            weakref.finalize(self, _free, lib, self.work)

    def __reduce__(self) -> Any:
        # a byte copy would share DAQP's allocations (freed twice): refuse, as daqp.Model does
        raise TypeError("a DAQP workspace cannot be copied or pickled; build the controller anew "
                        "(its QP workspace is set up at its first step)")

    def __deepcopy__(self, memo: Any) -> Any:
        return self.__reduce__()

    def set_settings(self, settings: dict[str, float]) -> None:
        """Change DAQP's settings (``primal_tol``, ``dual_tol``, ``zero_tol``, ``pivot_tol``,
        ``progress_tol``, ``cycle_tol``, ``iter_limit``); the others keep their values."""
        unknown = set(settings) - set(_SETTINGS_DOUBLES) - set(_SETTINGS_INTS)
        if unknown:
            raise KeyError(f"DAQP settings not set here: {sorted(unknown)}")
        address = self.settings_address
        for i, key in enumerate(_SETTINGS_DOUBLES):
            if key in settings:
                ctypes.c_double.from_address(address + 8 * i).value = float(settings[key])
        for key, off in _SETTINGS_INTS.items():
            if key in settings:
                ctypes.c_int.from_address(address + off).value = int(settings[key])

    def set_rows(self, A: np.ndarray) -> None:  # noqa: N803
        """New rows (the same shape), read at the next update (:data:`_UPDATE_M`)."""
        self.A = np.ascontiguousarray(A, dtype=np.float64)
        self.problem.A = self.A.ctypes.data if self.A.size else None

    def set_hessian(self, H: np.ndarray) -> None:  # noqa: N803
        """A new Hessian (the same shape), read at the next update."""
        self.H = np.ascontiguousarray(H, dtype=np.float64)
        self.problem.H = self.H.ctypes.data

    def update_bounds(self, *, rows_changed: bool = False, hessian_changed: bool = False) -> int:
        """``daqp_update_ldp``: re-read :attr:`lower`, :attr:`upper` (and the rows, H)."""
        mask = (_UPDATE_D | (_UPDATE_M if rows_changed else 0)
                | (_UPDATE_RINV if hessian_changed else 0))
        return int(_state["lib"].daqp_update_ldp(mask, self.work_address, self.problem_address))

    def solve(self) -> int:
        """``daqp_solve`` from the last active set: DAQP's exit flag (>= 1 solved)."""
        _state["lib"].daqp_solve(self.result_address, self.work_address)
        return int(self.result_ints[_EXITFLAG])

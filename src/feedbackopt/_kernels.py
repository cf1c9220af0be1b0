"""Compiled kernels of the hot loop (numba), each one pass over the rows or entries.

* :func:`kkt_dense`: the verification of a dense QP answer (:func:`feedbackopt._qp.verify_solution`);
* :func:`shift_bounds`: the shift of a QP into DAQP's least-distance form (:class:`~feedbackopt._qp.StepQP`);
* :func:`offset_bounds`, :func:`kept_bounds`: the bounds of the step QP, eq. (11);
* :func:`finish_box_step`: the end of a step with a box U (the clip of Lemma 2, the residual,
  the multiplier maps);
* :func:`screen_rows`, :func:`violated_rows`, :func:`scatter_kept`: the output-row screening
  of :class:`~feedbackopt.ProjectedGradient` and its check;
* :func:`lean_ldp_kernel`: a whole lean step (bounds, shift, DAQP's C solve, verification,
  step end) in one call, for DAQP's own workspace (:mod:`feedbackopt._daqp_c`,
  :func:`bind_daqp`).

A step of a dense problem with a hundred inputs spends about 11 µs in DAQP; the numpy code
around it (two dozen calls of about half a microsecond each, whatever the size) cost more
than the solver. These kernels do the same arithmetic in one call each. Without numba
(:func:`available` is False) the callers use their numpy versions, which give the same
results to round-off (``tests/test_kernels.py`` compares them).

Every array argument is float64 (the callers make sure of it; C-contiguous where they can),
so each kernel compiles once, at its first use, and is cached on disk by numba (in memory
where no cache location is writable, see :func:`compile_kernel`). The dot products allow
reassociation (SIMD); nothing else is relaxed: NaN and infinite values keep their IEEE
meaning.

This module imports nothing from feedbackopt (DAQP's functions are bound by name, see
:func:`bind_daqp`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["available", "bind_daqp", "compile_kernel", "finish_box_step", "kept_bounds",
           "kkt_dense", "lean_ldp_kernel", "offset_bounds", "scatter_kept", "screen_rows",
           "shift_bounds", "violated_rows"]

_FASTMATH = {"reassoc", "contract"}  # SIMD dot products; no "nnan"/"ninf": NaN must propagate
_state: dict[str, Any] = {}
# set by _get (the kernels a kernel calls) and bind_daqp (DAQP's C functions) before compiling
_has_nonfinite_c: Any = None
_offset_bounds_c: Any = None
_shift_bounds_c: Any = None
_kkt_dense_c: Any = None
_finish_box_step_c: Any = None
_daqp_update_ldp: Any = None
_daqp_solve: Any = None


def _kkt_dense(hx, f, R, lower, upper, x, lam, nb):  # noqa: ANN001, ANN202, N803, C901
    """The residuals of :func:`feedbackopt._qp.verify_solution`, in one pass over the rows."""
    n = x.size
    m = R.shape[0]
    nv = nb + m
    nan = math.nan
    for j in range(n):
        if not (math.isfinite(x[j]) and math.isfinite(hx[j])):
            return nan, nan, nan
    lmax = 0.0
    for i in range(nv):
        if not math.isfinite(lam[i]):
            return nan, nan, nan
        a = abs(lam[i])
        if a > lmax:
            lmax = a
    # E^T lam, E = [I (bounds); R]: the rows with a nonzero multiplier only
    et = np.zeros(n)
    for j in range(nb):
        et[j] = lam[j]
    v = np.empty(nv)
    for j in range(nb):
        v[j] = x[j]
    for i in range(m):
        row = R[i]
        s = 0.0
        for j in range(n):
            s += row[j] * x[j]
        v[nb + i] = s
        li = lam[nb + i]
        if li != 0.0:
            for j in range(n):
                et[j] += row[j] * li
    big_hx = 0.0
    big_f = 0.0
    big_et = 0.0
    stat = 0.0
    for j in range(n):
        a = abs(hx[j])
        big_hx = a if a > big_hx else big_hx
        a = abs(f[j])
        big_f = a if a > big_f else big_f
        a = abs(et[j])
        big_et = a if a > big_et else big_et
        a = abs(hx[j] + f[j] + et[j])
        stat = a if a > stat else stat
    if not (math.isfinite(stat) and math.isfinite(big_f) and math.isfinite(big_et)):
        return nan, nan, nan
    dual = stat / (1.0 + max(big_hx, big_f, big_et))
    if nv == 0:
        return 0.0, dual, 0.0
    vmax = 0.0
    for i in range(nv):
        if lower[i] != lower[i] or upper[i] != upper[i]:
            return nan, dual, nan
        if not math.isfinite(v[i]):
            return nan, dual, nan
        a = abs(v[i])
        vmax = a if a > vmax else vmax
    vscale = 1.0 + vmax
    cap = 1e6 * vscale
    primal = 0.0
    comp = 0.0
    for i in range(nv):
        vi = v[i]
        a = vi - upper[i]
        primal = a if a > primal else primal
        a = lower[i] - vi
        primal = a if a > primal else primal
        li = lam[i]
        if li > 0.0:
            gap = min(upper[i] - vi, cap)
            a = li * gap
        elif li < 0.0:
            gap = min(vi - lower[i], cap)
            a = -li * gap
        else:
            continue
        comp = a if a > comp else comp
    return primal / vscale, dual, comp / ((1.0 + lmax) * vscale)


def _shift_bounds(lower, upper, R, s, nb, lo_out, hi_out):  # noqa: ANN001, ANN202, N803
    """``lo_out = lower + E s``, ``hi_out = upper + E s`` with ``E = [I (bounds); R]``."""
    n = s.size
    for j in range(nb):
        lo_out[j] = lower[j] + s[j]
        hi_out[j] = upper[j] + s[j]
    for i in range(R.shape[0]):
        row = R[i]
        t = 0.0
        for j in range(n):
            t += row[j] * s[j]
        lo_out[nb + i] = lower[nb + i] + t
        hi_out[nb + i] = upper[nb + i] + t


def _offset_bounds(lower, upper, head, tail, scale, lo_out, hi_out):  # noqa: ANN001, ANN202
    """``lo_out = (lower - [head; tail]) * scale`` and the same for ``upper`` (elementwise)."""
    k = head.size
    for i in range(k):
        lo_out[i] = (lower[i] - head[i]) * scale[i]
        hi_out[i] = (upper[i] - head[i]) * scale[i]
    for i in range(tail.size):
        lo_out[k + i] = (lower[k + i] - tail[i]) * scale[k + i]
        hi_out[k + i] = (upper[k + i] - tail[i]) * scale[k + i]


def _finish_box_step(u, w, alpha, lo, hi, lam, gather, mult_scale):  # noqa: ANN001, ANN202
    """``u+ = clip(u + alpha w, lo, hi)``, ``|u+ - u| / alpha`` and the mapped multipliers.

    The multipliers: ``max(lam[gather] * mult_scale, 0)`` and where they are positive.
    The clip and the multipliers are the numpy code's operations in its order (bit for
    bit; NaN stays NaN); the residual's sum may differ from BLAS's by round-off.
    """
    p = u.size
    u_next = np.empty(p)
    r2 = 0.0
    for j in range(p):
        t = u[j] + alpha * w[j]
        if t < lo[j]:
            t = lo[j]
        if t > hi[j]:
            t = hi[j]
        u_next[j] = t
        d = t - u[j]
        r2 += d * d
    k = gather.size
    mult = np.empty(k)
    active = np.empty(k, dtype=np.bool_)
    for i in range(k):
        m = lam[gather[i]] * mult_scale[i]
        if m < 0.0:
            m = 0.0
        mult[i] = m
        active[i] = m > 0.0
    return u_next, mult, active, math.sqrt(r2) / alpha


def _screen_rows(rows, cand, lo, hi, u, my, lower, upper, always):  # noqa: ANN001, ANN202
    """The output rows that can reach a bound in this step, by the rule of ProjectedGradient.

    ``du_j = max(hi_j - u_j, u_j - lo_j)``; candidate row i is kept when
    ``min(upper_i - my_i, my_i - lower_i) <= reach_i + 1e-9 (|my_i| + reach_i) + 1e-12`` with
    ``reach_i = sum_j |rows_ij| du_j``; rows with ``always[i]`` are kept whatever. Returns
    the kept rows in increasing order, or an empty array with a negative count when some
    ``du_j`` is not finite (then every row is kept).
    """
    p = u.size
    du = np.empty(p)
    for j in range(p):
        d = max(hi[j] - u[j], u[j] - lo[j])
        if not math.isfinite(d):
            return np.empty(0, dtype=np.intp), -1
        du[j] = d
    n = always.size
    keep = always.copy()
    for k in range(cand.size):
        i = cand[k]
        row = rows[i]
        reach = 0.0
        for j in range(p):
            reach += abs(row[j]) * du[j]
        margin = min(upper[i] - my[i], my[i] - lower[i])
        if margin <= reach + (1e-9 * (abs(my[i]) + reach) + 1e-12):
            keep[i] = True
    count = 0
    for i in range(n):
        if keep[i]:
            count += 1
    out = np.empty(count, dtype=np.intp)
    count = 0
    for i in range(n):
        if keep[i]:
            out[count] = i
            count += 1
    return out, count


def _kept_bounds(in_lo, in_hi, head, in_scale, out_lo, out_hi, my, out_scale, keep):  # noqa: ANN001, ANN202
    """The QP bounds with the kept output rows only: ``(bound - value) * scale``, inputs first."""
    k = head.size
    m = keep.size
    lo = np.empty(k + m)
    hi = np.empty(k + m)
    for i in range(k):
        lo[i] = (in_lo[i] - head[i]) * in_scale[i]
        hi[i] = (in_hi[i] - head[i]) * in_scale[i]
    for t in range(m):
        i = keep[t]
        lo[k + t] = (out_lo[i] - my[i]) * out_scale[i]
        hi[k + t] = (out_hi[i] - my[i]) * out_scale[i]
    return lo, hi


def _violated_rows(rows, w, alpha, my, lower, upper, keep):  # noqa: ANN001, ANN202
    """The rows not kept that the predicted output ``my + alpha rows w`` violates (1e-9 relative)."""
    n, p = rows.shape
    kept = np.zeros(n, dtype=np.bool_)
    for t in range(keep.size):
        kept[keep[t]] = True
    bad = np.zeros(n, dtype=np.bool_)
    count = 0
    for i in range(n):
        if kept[i]:
            continue
        row = rows[i]
        t = 0.0
        for j in range(p):
            t += row[j] * w[j]
        pred = my[i] + alpha * t
        tol = 1e-9 * (1.0 + abs(my[i]))
        if pred > upper[i] + tol or pred < lower[i] - tol or pred != pred:
            bad[i] = True
            count += 1
    return np.flatnonzero(bad), count


def _scatter_kept(lam, n_in, keep, n_out, sides):  # noqa: ANN001, ANN202
    """The QP's multipliers (inputs, then the kept output rows) over all rows, and the kept count."""
    out = np.zeros(n_in + n_out)
    for i in range(n_in):
        out[i] = lam[i]
    kept = 0
    for t in range(keep.size):
        out[n_in + keep[t]] = lam[n_in + t]
        kept += sides[keep[t]]
    return out, kept


def _has_nonfinite(v):  # noqa: ANN001, ANN202
    """Whether a vector holds a NaN or an infinity (one pass; any layout, read-only too)."""
    t = 0.0
    for j in range(v.size):
        t += v[j] * 0.0  # NaN for a NaN or an infinity
    return t != t


def _lean_ldp_step(u, my, gu, gy, jac, bnd, bufs, rows, hfac, hmat, xl, resi, box, gather,  # noqa: ANN001, ANN202, C901, PLR0912
                   mult_scale, ints, alpha):
    """One whole lean step of ProjectedGradient on DAQP's C workspace (see :func:`lean_ldp_kernel`)."""
    n = u.size
    nan = math.nan
    e = np.empty(0)
    # which input is not finite: codes -101 .. -104
    code = (-101 if _has_nonfinite_c(u) else -102 if _has_nonfinite_c(my)
            else -103 if _has_nonfinite_c(gu) else -104 if _has_nonfinite_c(gy) else 0)
    if code:
        return code, nan, nan, nan, e, e, e, np.empty(0, dtype=np.bool_), nan
    f = gu.copy()  # eq. (7): grad_u + J^T grad_y (J^T 0 = 0 is not formed)
    for i in range(gy.size):
        g = gy[i]
        if g != 0.0:
            row = jac[i]
            for j in range(n):
                f[j] += row[j] * g
    for j in range(n):
        if not math.isfinite(f[j]):
            return -105, nan, nan, nan, e, e, e, np.empty(0, dtype=np.bool_), nan
    nb, work, problem, result, mask = ints[0], ints[1], ints[2], ints[3], ints[4]
    lo, hi, lo_s, hi_s = bufs[0], bufs[1], bufs[2], bufs[3]
    _offset_bounds_c(bnd[0], bnd[1], u, my, bnd[2], lo, hi)
    if hfac.shape[0] == 0:  # H = I: z = x + f
        sh = f
    else:  # z = x + H^-1 f, H = L L^T (hfac = L): forward, then backward substitution
        sh = np.empty(n)
        for i in range(n):
            t = f[i]
            for j in range(i):
                t -= hfac[i, j] * sh[j]
            sh[i] = t / hfac[i, i]
        for i in range(n - 1, -1, -1):
            t = sh[i]
            for j in range(i + 1, n):
                t -= hfac[j, i] * sh[j]
            sh[i] = t / hfac[i, i]
    _shift_bounds_c(lo, hi, rows, sh, nb, lo_s, hi_s)
    flag = _daqp_update_ldp(np.int32(mask), work, problem)
    if flag >= 0:
        _daqp_solve(result, work)
        flag = resi[8]
    if flag < 1:
        return flag, nan, nan, nan, e, e, e, np.empty(0, dtype=np.bool_), nan
    x = np.empty(n)
    for j in range(n):
        x[j] = xl[j] - sh[j]
    lam = xl[n:]
    if hmat.shape[0] == 0:
        hx = x
    else:
        hx = np.empty(n)
        for i in range(n):
            t = 0.0
            for j in range(n):
                t += hmat[i, j] * x[j]
            hx[i] = t
    prim, dual, comp = _kkt_dense_c(hx, f, rows, lo, hi, x, lam, nb)
    u_next, mult, act, res = _finish_box_step_c(u, x, alpha, box[0], box[1], lam, gather, mult_scale)
    return flag, prim, dual, comp, x, u_next, mult, act, res


#: the kernels whose sums of products may be reassociated (SIMD); the others are elementwise
_SIMD = frozenset({"kkt_dense", "shift_bounds", "screen_rows", "violated_rows", "lean_ldp_step"})
#: kernels that call other kernels: compiled after them (they are globals of this module)
_CALLS = {"lean_ldp_step": ("has_nonfinite", "offset_bounds", "shift_bounds", "kkt_dense",
                             "finish_box_step")}


def available() -> bool:
    """Whether the compiled kernels can be used (numba importable); imports numba once."""
    if "ok" not in _state:
        try:
            import numba  # noqa: F401
        except Exception:  # noqa: BLE001 - any failure to load numba: the numpy code runs
            _state["ok"] = False
        else:
            _state["ok"] = True
    return bool(_state["ok"])


def compile_kernel(fn: Any, *, fastmath: bool = False) -> Any:
    """``numba.njit(fn)``, cached on disk where numba finds a writable place, in memory if not.

    numba caches next to the source file, else in the user's cache directory
    (``NUMBA_CACHE_DIR`` sets it); an installation that can write to neither (a read-only
    site-packages and no writable HOME) compiles in memory, once per process.
    """
    import numba

    opts: dict[str, Any] = {"nogil": True, "fastmath": _FASTMATH if fastmath else False}
    try:
        return numba.njit(cache=True, **opts)(fn)
    except RuntimeError:  # "cannot cache function ...: no locator available"
        return numba.njit(cache=False, **opts)(fn)


def _get(name: str) -> Any:
    """The compiled kernel ``name`` (compiled or loaded from the cache at its first use)."""
    kernel = _state.get(name)
    if kernel is None:
        for callee in _CALLS.get(name, ()):
            globals()[f"_{callee}_c"] = _get(callee)
        kernel = _state[name] = compile_kernel(globals()["_" + name], fastmath=name in _SIMD)
    return kernel


def kkt_dense(hx: np.ndarray, f: np.ndarray, R: np.ndarray, lower: np.ndarray,  # noqa: N803
              upper: np.ndarray, x: np.ndarray, lam: np.ndarray, nb: int
              ) -> tuple[float, float, float]:
    """Residuals (primal, dual, complementarity) of a dense QP answer, compiled.

    The same definitions as :func:`feedbackopt._qp.verify_solution`; ``hx = H x``,
    ``R`` of shape (m, n) (m may be 0), ``lower``/``upper``/``lam`` of length nb + m.
    Call :func:`available` first.
    """
    res = _get("kkt_dense")(hx, f, R, lower, upper, x, lam, nb)
    return float(res[0]), float(res[1]), float(res[2])


def shift_bounds(lower: np.ndarray, upper: np.ndarray, R: np.ndarray, s: np.ndarray,  # noqa: N803
                 nb: int, lo_out: np.ndarray, hi_out: np.ndarray) -> None:
    """``lo_out = lower + E s`` and ``hi_out = upper + E s`` (``E = [I; R]``), compiled."""
    _get("shift_bounds")(lower, upper, R, s, nb, lo_out, hi_out)


def offset_bounds(lower: np.ndarray, upper: np.ndarray, head: np.ndarray, tail: np.ndarray,
                  scale: np.ndarray, lo_out: np.ndarray, hi_out: np.ndarray) -> None:
    """``lo_out = (lower - [head; tail]) * scale``, ``hi_out`` likewise, compiled (no concatenation)."""
    _get("offset_bounds")(lower, upper, head, tail, scale, lo_out, hi_out)


def finish_box_step(u: np.ndarray, w: np.ndarray, alpha: float, lo: np.ndarray, hi: np.ndarray,
                    lam: np.ndarray, gather: np.ndarray, mult_scale: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """The end of a step with a box U, compiled: ``(u+, multipliers, active, residual)``.

    ``u+ = clip(u + alpha w, lo, hi)`` (Lemma 2 exactly), the residual ``|u+ - u| / alpha``,
    the multipliers ``max(lam[gather] * mult_scale, 0)`` and the mask where they are positive.
    """
    u_next, mult, active, res = _get("finish_box_step")(u, w, alpha, lo, hi, lam, gather, mult_scale)
    return u_next, mult, active, float(res)


def screen_rows(rows: np.ndarray, cand: np.ndarray, lo: np.ndarray, hi: np.ndarray, u: np.ndarray,
                my: np.ndarray, lower: np.ndarray, upper: np.ndarray, always: np.ndarray
                ) -> np.ndarray | None:
    """The screening rule of ProjectedGradient on dense rows, compiled.

    ``rows`` (n, p) are the output rows ``M J``, ``cand`` the rows to test, ``always`` a
    bool mask of rows kept whatever, ``lo``/``hi`` U's box. Returns the kept rows
    (increasing), or None when U's box gives no finite bound (every row is kept).
    """
    keep, count = _get("screen_rows")(rows, cand, lo, hi, u, my, lower, upper, always)
    return None if count < 0 else keep


def kept_bounds(in_lo: np.ndarray, in_hi: np.ndarray, head: np.ndarray, in_scale: np.ndarray,
                out_lo: np.ndarray, out_hi: np.ndarray, my: np.ndarray, out_scale: np.ndarray,
                keep: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(lower, upper)`` of the screened QP: input rows, then the kept output rows, compiled."""
    lo, hi = _get("kept_bounds")(in_lo, in_hi, head, in_scale, out_lo, out_hi, my, out_scale, keep)
    return lo, hi


def violated_rows(rows: np.ndarray, w: np.ndarray, alpha: float, my: np.ndarray, lower: np.ndarray,
                  upper: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """The rows not in ``keep`` that ``my + alpha rows w`` violates (or makes NaN), compiled."""
    bad, _ = _get("violated_rows")(rows, w, alpha, my, lower, upper, keep)
    return bad


def scatter_kept(lam: np.ndarray, n_in: int, keep: np.ndarray, n_out: int, sides: np.ndarray
                 ) -> tuple[np.ndarray, int]:
    """The screened QP's multipliers spread over all rows, and ``sides[keep].sum()``, compiled."""
    out, kept = _get("scatter_kept")(lam, n_in, keep, n_out, sides)
    return out, int(kept)


def bind_daqp(library: str) -> None:
    """Make DAQP's C functions callable from :func:`lean_ldp_kernel`'s step (once per process).

    ``library`` is the path of the installed daqp module, whose shared object exports
    ``daqp_update_ldp`` and ``daqp_solve``; it is loaded into the process' symbol table
    and the two are declared to numba by name (so the compiled step stays cacheable).
    """
    if "daqp" in _state:
        return
    import llvmlite.binding as llvm
    from numba import types

    llvm.load_library_permanently(library)
    i32, i64 = types.int32, types.int64  # pointers passed as addresses (int64)
    globals()["_daqp_update_ldp"] = types.ExternalFunction("daqp_update_ldp", i32(i32, i64, i64))
    globals()["_daqp_solve"] = types.ExternalFunction("daqp_solve", types.void(i64, i64))
    _state["daqp"] = library


def lean_ldp_kernel() -> Any:
    """The compiled step ``f(u, my, gu, gy, jac, bnd, bufs, rows, hfac, hmat, xl, resi, box,
    gather, mult_scale, ints, alpha)``, kept by its caller for the hot loop.

    The QP of eq. (11), DAQP, the verification and eq. (6) in one call, for a box U and a
    QP in DAQP's least-distance form (:class:`feedbackopt._qp.StepQP` on a
    :class:`feedbackopt._daqp_c.Workspace`): the finiteness of ``u``, ``my``, ``gu`` and
    ``gy`` (a failure returns the code -101, -102, -103 or -104 first), the linear term
    ``f = gu + jac^T gy`` of eq. (7) (-105 if it overflows), the bounds
    ``(bnd[0|1] - [u; my]) * bnd[2]`` into ``bufs[0|1]`` (:func:`offset_bounds`), their
    shift by ``E H^-1 f`` into ``bufs[2|3]``, which the workspace reads (:func:`shift_bounds`;
    ``H = hfac hfac^T`` with ``hfac`` lower triangular, or H = I when ``hfac`` and ``hmat = H``
    are empty), DAQP's update (``ints``: ``nb``, the workspace, problem and result addresses,
    the ``daqp_update_ldp`` mask) and warm solve, ``x = z - H^-1 f``, the residuals of
    :func:`kkt_dense` and :func:`finish_box_step` with U's box ``box[0|1]``.

    The compiled step returns ``(code, primal, dual, complementarity, x, u+, multipliers,
    active, residual)``: ``code`` is DAQP's exit flag (>= 1 solved) or one of the codes
    above; when it is below 1 the arrays are empty. Call :func:`bind_daqp` first.
    """
    return _get("lean_ldp_step")

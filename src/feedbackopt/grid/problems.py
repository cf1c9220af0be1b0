"""Problem builders for grids: voltage band, loading limits, inverter capability, costs.

All builders read the limits of a :class:`~feedbackopt.grid.plant.GridPlant`
(those of its network file) unless you override them.
"""

from __future__ import annotations

import math
import warnings
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._validation import as_vector, check_positive
from ..errors import InvalidArgumentError
from ..problem import Cost, Problem
from ..sets import Box, ConstraintSet, Polyhedron
from .plant import GridPlant

FloatArray = NDArray[np.float64]

__all__ = ["capability_set", "CapabilitySet", "voltage_loading_set", "setpoint_cost",
           "grid_problem"]


def _per_element(value: float | ArrayLike | None, default: FloatArray, name: str) -> FloatArray:
    if value is None:
        return default.astype(float).copy()
    if np.ndim(value) == 0:
        if isinstance(value, (str, bytes, bool)) or not np.isreal(value):
            raise InvalidArgumentError(f"{name} must be a number or one per element, got {value!r}")
        x = float(value)  # type: ignore[arg-type]
        if math.isnan(x):
            raise InvalidArgumentError(f"{name} must be a number, got nan")
        return np.full(default.shape, x)
    return as_vector(value, name, size=default.size, allow_inf=True)


def capability_set(plant: GridPlant, *, facets: int = 32,
                   polygon: Literal["inscribed", "circumscribed"] = "inscribed",
                   power_factor: bool = True) -> ConstraintSet:
    """The units' capability: P box, Q box, the S circle as a polygon, power-factor limits.

    Parameters
    ----------
    plant : GridPlant
        Where the units and their limits come from (``p_min``, ``p_max``, ``q_min``,
        ``q_max``, ``s_inv``, ``pf_min``; NaN means no such limit).
    facets : int
        Number of facets N >= 4 of the polygon replacing ``p^2 + q^2 <= s_inv^2``
        (a multiple of 4 keeps the points ``(+-s_inv, 0)`` and ``(0, +-s_inv)``).
    polygon : {"inscribed", "circumscribed"}
        "inscribed" (vertices on the circle; never exceeds the rating, gives away at
        most ``1 - cos(pi / N)`` of it) or "circumscribed" (facets tangent to the
        circle; exceeds the rating by at most ``1 / cos(pi / N) - 1``).
    power_factor : bool
        Impose ``|q| <= tan(arccos(pf_min)) |p|`` where ``pf_min`` is given. For a
        unit that can both generate and consume this set is not convex: it is
        skipped with a warning.

    Returns
    -------
    Box or Polyhedron
        A :class:`~feedbackopt.Box` when only P and Q bounds apply (DAQP handles it
        as simple bounds, faster), else a :class:`~feedbackopt.Polyhedron`. Input
        layout ``u = [p_1..p_m, q_1..q_m]``.
    """
    if isinstance(facets, bool) or not isinstance(facets, (int, np.integer)) or facets < 4:
        raise InvalidArgumentError(f"facets must be an int >= 4, got {facets!r}")
    if polygon not in ("inscribed", "circumscribed"):
        raise InvalidArgumentError(
            f"polygon must be 'inscribed' or 'circumscribed', got {polygon!r}"
        )
    g = plant.units
    m = plant.n_units
    p_lo, p_hi = g["p_min"].to_numpy(float), g["p_max"].to_numpy(float)
    q_lo = np.where(np.isnan(g["q_min"].to_numpy(float)), -np.inf, g["q_min"].to_numpy(float))
    q_hi = np.where(np.isnan(g["q_max"].to_numpy(float)), np.inf, g["q_max"].to_numpy(float))
    sc = plant.unit_scale
    p_lo, p_hi, q_lo, q_hi = p_lo / sc, p_hi / sc, q_lo / sc, q_hi / sc
    lower = np.concatenate([p_lo, q_lo])
    upper = np.concatenate([p_hi, q_hi])
    rows: list[FloatArray] = []
    rhs: list[float] = []
    s_inv = g["s_inv"].to_numpy(float) / sc
    theta = (2 * np.arange(facets) + 1) * np.pi / facets  # facet normals
    half = np.pi / facets
    radius = np.cos(half) if polygon == "inscribed" else 1.0
    for k in range(m):
        if not np.isnan(s_inv[k]):
            for th in theta:
                c, s = np.cos(th), np.sin(th)
                # dominated by its mirror image on this side of q (when P is fixed at 0,
                # both sides qualify: keep the p >= 0 side, which then bounds q)
                if (p_lo[k] >= 0 and c < -1e-12) or (p_hi[k] <= 0 and p_lo[k] < 0
                                                     and c > 1e-12):
                    continue
                r = s_inv[k] * radius
                corners_p = (p_lo[k], p_hi[k])
                corners_q = (q_lo[k], q_hi[k])
                reach = max(c * pp + s * qq for pp in corners_p for qq in corners_q)
                if reach <= r:
                    continue  # the P/Q box lies inside this facet
                # the facet's edge runs between two vertices; if the P/Q box cuts all of
                # it away, the facet is redundant
                ends = s_inv[k] * radius / np.cos(half) * np.array(
                    [[np.cos(th - half), np.sin(th - half)], [np.cos(th + half), np.sin(th + half)]])
                tol = 1e-9 * s_inv[k]  # an edge ending exactly on a box side is kept
                if (np.all(ends[:, 0] > p_hi[k] + tol) or np.all(ends[:, 0] < p_lo[k] - tol)
                        or np.all(ends[:, 1] > q_hi[k] + tol)
                        or np.all(ends[:, 1] < q_lo[k] - tol)):
                    continue
                row = np.zeros(2 * m)
                row[k], row[m + k] = c, s
                rows.append(row)
                rhs.append(r)
        pf = g["pf_min"].to_numpy(float)[k]
        if power_factor and not np.isnan(pf) and pf < 1.0 or (power_factor and pf == 1.0):
            _power_factor_rows(k, m, pf, p_lo[k], p_hi[k], rows, rhs)
    if not rows:
        return Box(lower, upper)
    a_box, b_box = Box(lower, upper).as_inequalities()
    if hasattr(a_box, "toarray"):  # a large box comes sparse (sets.DENSE_BOX_MAX)
        a_box = a_box.toarray()
    return CapabilitySet(np.vstack([a_box, np.array(rows)]), np.concatenate([b_box, rhs]), m)

def _power_factor_rows(k: int, m: int, pf: float, p_lo: float, p_hi: float,
                       rows: list[FloatArray], rhs: list[float]) -> None:
    """Append ``|q_k| <= tan(arccos(pf)) |p_k|`` as two rows of ``u = [p; q]`` (m units).

    For a unit that only generates or only consumes; one that can do both gets a warning
    and no rows (the set would not be convex).
    """
    t = np.tan(np.arccos(pf))
    if p_lo >= 0:
        sign = 1.0
    elif p_hi <= 0:
        sign = -1.0
    else:
        warnings.warn(
            f"unit {k} can both generate and consume (p_min < 0 < p_max): its "
            "power-factor limit makes a non-convex set and is skipped",
            UserWarning, stacklevel=3)  # capability_set's caller
        return
    for qs in (1.0, -1.0):
        row = np.zeros(2 * m)
        row[m + k] = qs
        row[k] = -sign * t
        rows.append(row)
        rhs.append(0.0)



class CapabilitySet(Polyhedron):
    """A :class:`~feedbackopt.Polyhedron` whose rows each involve one unit's (p_k, q_k) only.

    Being a product of 2-D polygons, its bounding box is computed exactly unit by
    unit (from the polygons' vertices) instead of by ``2 * dim`` linear programs.

    Parameters
    ----------
    A, b : array_like
        ``A u <= b``; every row must involve at most the columns ``k`` and ``m + k``.
    n_units : int
        m.
    """

    def __init__(self, A: ArrayLike, b: ArrayLike, n_units: int) -> None:  # noqa: N803
        super().__init__(A, b)
        m = int(n_units)
        nz = self.matrix != 0
        cols = np.arange(2 * m)
        unit_of_col = np.where(cols < m, cols, cols - m)
        for i in range(self.matrix.shape[0]):
            units = np.unique(unit_of_col[nz[i]])
            if units.size > 1:
                raise InvalidArgumentError(f"row {i} couples units {units.tolist()}")
        self.n_units = m

    def bounding_box(self) -> tuple[FloatArray, FloatArray]:
        """Smallest box containing the set, from the vertices of each unit's polygon."""
        m = self.n_units
        a, b = self.as_inequalities()
        lo = np.full(2 * m, -np.inf)
        hi = np.full(2 * m, np.inf)
        big = 1e15
        for k in range(m):
            sel = (a[:, k] != 0) | (a[:, m + k] != 0)
            ak = np.vstack([a[sel][:, [k, m + k]], np.eye(2), -np.eye(2)])
            bk = np.concatenate([b[sel], np.full(4, big)])
            i, j = np.triu_indices(ak.shape[0], 1)
            det = ak[i, 0] * ak[j, 1] - ak[i, 1] * ak[j, 0]
            ok = np.abs(det) > 1e-12
            i, j, det = i[ok], j[ok], det[ok]
            x = (bk[i] * ak[j, 1] - ak[i, 1] * bk[j]) / det
            yv = (ak[i, 0] * bk[j] - bk[i] * ak[j, 0]) / det
            pts = np.column_stack([x, yv])
            feas = np.all(pts @ ak.T <= bk + 1e-9 * (1.0 + np.abs(bk)), axis=1)
            pts = pts[feas]
            if pts.size == 0:
                continue
            for col, vals in ((k, pts[:, 0]), (m + k, pts[:, 1])):
                vmin, vmax = float(vals.min()), float(vals.max())
                lo[col] = -np.inf if vmin <= -0.5 * big else vmin
                hi[col] = np.inf if vmax >= 0.5 * big else vmax
        return lo, hi


def voltage_loading_set(plant: GridPlant, *, v_min: float | ArrayLike | None = None,
                        v_max: float | ArrayLike | None = None,
                        max_loading: float | ArrayLike | None = None,
                        max_transformer_loading: float | ArrayLike | None = None) -> Box:
    """The output set: voltage band on every bus and loading limits on every branch.

    Parameters
    ----------
    plant : GridPlant
        The plant (its file's limits are the defaults).
    v_min, v_max : float or array_like (n_buses,), optional
        Voltage band in pu.
    max_loading : float or array_like (n_lines,), optional
        Largest line loading (1.0 = 100 %); also the transformers' unless
        ``max_transformer_loading`` is given.
    max_transformer_loading : float or array_like (n_transformers,), optional
        Largest transformer loading.

    Returns
    -------
    Box
        ``[v_min, v_max]`` per bus, ``[-inf, max]`` per branch, unbounded losses. On a
        plant with ``line_ends=True`` the limit of each line is on its two ends (the rows
        ``line_loading[i from]``, ``line_loading[i to]``) and its ``max(from, to)`` row is
        free: the same feasible set, without the kink in the QP's rows.
    """
    lo_v = _per_element(v_min, plant.v_min, "v_min")
    hi_v = _per_element(v_max, plant.v_max, "v_max")
    bad = np.flatnonzero(lo_v > hi_v)
    if bad.size:
        i = int(bad[0])
        raise InvalidArgumentError(f"v_min[{i}] = {lo_v[i]:g} > v_max[{i}] = {hi_v[i]:g}")
    line = _per_element(max_loading, plant.line_max_loading, "max_loading")
    if max_transformer_loading is None and max_loading is not None and np.ndim(max_loading) == 0:
        max_transformer_loading = max_loading
    trafo = _per_element(max_transformer_loading, plant.transformer_max_loading,
                         "max_transformer_loading")
    for name, arr in (("max_loading", line), ("max_transformer_loading", trafo)):
        if np.any(arr <= 0):
            raise InvalidArgumentError(f"{name} must be > 0")
    ends = plant.line_end_slice
    n_ends = 0 if ends is None else 2 * plant.n_lines
    n_extra = plant.n_outputs - plant.n_buses - plant.n_lines - plant.n_transformers - n_ends
    lower = np.concatenate([lo_v, np.full(plant.n_outputs - plant.n_buses, -np.inf)])
    if ends is None:
        upper = np.concatenate([hi_v, line, trafo, np.full(n_extra, np.inf)])
    else:  # each end limited on its own (smooth rows); their maximum left free
        upper = np.concatenate([hi_v, np.full(plant.n_lines, np.inf), trafo,
                                np.full(n_extra, np.inf), line, line])
    return Box(lower, upper)


def setpoint_cost(plant: GridPlant, *, voltage_weight: float = 0.0, v_ref: float = 1.0,
                  loss_weight: float = 0.0) -> Cost:
    """The peer's set-point cost, plus optional output terms.

    .. math::

        \\Phi(u, y) = \\sum_k c_{1,p} p_k + c_{2,p} (p_k - p_{norm,k})^2
                    + c_{1,q} q_k + c_{2,q} (q_k - q_{norm,k})^2
                    + w_v \\sum_i (|V_i| - v_{ref})^2 + w_l P_{loss}

    with ``p``, ``q`` in W and var and the coefficients of the units' table (per W,
    as in grid-feedback-optimizer's files), divided by ``unit_scale**2`` (1e6 for kW):
    so that in the plant's input unit the gradient step of a given ``step_size`` is
    the same step as the peer's with that step size (``step_size=0.5`` and
    ``c2 = 1`` jump straight to ``p_norm``). The voltage and loss terms are added
    in these units; the losses are in the plant's ``power_unit``.

    Parameters
    ----------
    plant : GridPlant
        Units and their coefficients ``c1_p, c2_p, c1_q, c2_q, p_norm, q_norm``.
    voltage_weight : float
        w_v >= 0, weight of the squared voltage deviation from ``v_ref`` (pu).
    v_ref : float
        Reference voltage (pu).
    loss_weight : float
        w_l >= 0, weight of the branch losses (W); needs ``GridPlant(losses=True)``.

    Returns
    -------
    Cost
    """
    g = plant.units
    m = plant.n_units
    sc = plant.unit_scale
    # Phi_peer(sc u) / sc^2 = c1 u / sc + c2 (u - u_norm / sc)^2
    c1 = np.concatenate([g["c1_p"].to_numpy(float), g["c1_q"].to_numpy(float)]) / sc
    c2 = np.concatenate([g["c2_p"].to_numpy(float), g["c2_q"].to_numpy(float)])
    u_norm = np.concatenate([g["p_norm"].to_numpy(float), g["q_norm"].to_numpy(float)]) / sc
    wv = check_positive(voltage_weight, "voltage_weight", allow_zero=True)
    wl = check_positive(loss_weight, "loss_weight", allow_zero=True)
    if wl and plant.losses_index is None:
        raise InvalidArgumentError("loss_weight > 0 needs a plant built with losses=True")
    vs = plant.voltage_slice
    li = plant.losses_index
    n = plant.n_outputs
    assert c1.size == 2 * m

    def fun(u: FloatArray, y: FloatArray) -> float:
        d = u - u_norm
        val = float(c1 @ u + c2 @ (d * d))
        if wv:
            dv = y[vs] - v_ref
            val += wv * float(dv @ dv)
        if wl:
            val += wl * float(y[li])
        return val

    def grad_u(u: FloatArray, y: FloatArray) -> FloatArray:
        return c1 + 2.0 * c2 * (u - u_norm)

    zero = np.zeros(n)

    def grad_y(u: FloatArray, y: FloatArray) -> FloatArray:
        if not (wv or wl):
            return zero
        gy = np.zeros(n)
        if wv:
            gy[vs] = 2.0 * wv * (y[vs] - v_ref)
        if wl:
            gy[li] = wl
        return gy

    return Cost(fun, grad_u, grad_y)


def grid_problem(plant: GridPlant, *, v_min: float | ArrayLike | None = None,
                 v_max: float | ArrayLike | None = None,
                 max_loading: float | ArrayLike | None = None,
                 max_transformer_loading: float | ArrayLike | None = None,
                 facets: int = 32, polygon: Literal["inscribed", "circumscribed"] = "inscribed",
                 voltage_weight: float = 0.0, loss_weight: float = 0.0) -> Problem:
    """A :class:`~feedbackopt.Problem` for ``plant``: capability set, voltage band and
    loading limits, set-point cost.

    Parameters
    ----------
    plant : GridPlant
        The plant.
    v_min, v_max, max_loading, max_transformer_loading : float or array_like, optional
        Output limits, see :func:`voltage_loading_set` (default: the network's).
    facets, polygon : int, str
        The S circle's polygon, see :func:`capability_set`.
    voltage_weight, loss_weight : float
        Output terms of the cost, see :func:`setpoint_cost`.

    Returns
    -------
    Problem
        With ``output_names`` set to :func:`~feedbackopt.grid.labels.output_labels` (the
        messages name buses and branches); a warning when a slack bus, which no set-point can
        move, is held outside its band.

    Notes
    -----
    On a three-phase plant (:class:`~feedbackopt.grid.three_phase.ThreePhaseGridPlant`)
    this is :func:`~feedbackopt.grid.three_phase.problems.three_phase_problem` (the bands
    and limits per phase, the VUF at most 2 %).
    """
    if getattr(plant, "phases", 1) == 3:
        from .three_phase.problems import three_phase_problem

        if loss_weight:
            raise InvalidArgumentError("loss_weight: the three-phase plant has no losses output")
        return three_phase_problem(plant, v_min=v_min, v_max=v_max,  # type: ignore[arg-type]
                                   max_loading=max_loading,
                                   max_transformer_loading=max_transformer_loading,
                                   facets=facets, polygon=polygon,
                                   voltage_weight=voltage_weight)
    cost = setpoint_cost(plant, voltage_weight=voltage_weight, loss_weight=loss_weight)
    u_set = capability_set(plant, facets=facets, polygon=polygon)
    y_set = voltage_loading_set(plant, v_min=v_min, v_max=v_max, max_loading=max_loading,
                                max_transformer_loading=max_transformer_loading)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="input_set is unbounded")
        problem = Problem(cost, u_set, y_set)
    lo, hi = u_set.bounding_box()
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        warnings.warn("some units have unbounded reactive power (no s_inv, q_min/q_max or "
                      "pf_min): the input set is not compact", UserWarning, stacklevel=2)
    from .labels import annotate_problem  # output names for messages; a slack outside its band

    annotate_problem(problem, plant, stacklevel=2)
    return problem

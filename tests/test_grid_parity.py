"""The two engines on every covered net: the same power flow, and the analytic sensitivity of
the power-grid-model engine against finite differences through power-grid-model itself.

Parity: the same outputs (bus, line and transformer labels in the same order: fused buses
one output, de-energized parts left out, three-winding transformers after the two-winding
ones) with the same limits, and at the same set-points bus voltages within 1e-4 pu and
branch loadings within 1e-3 between power-grid-model (pandapower net converted through
power-grid-model-io) and pandapower's own Newton-Raphson, and the two analytic sensitivities within 1e-3 of each
block's largest entry (nets up to 1000 buses). Where power-grid-model cannot
model a net (gens: no PV buses in power-grid-model 1.12; xward, impedance), the net is
refused with a message naming the element and the engine that can run it, and that
refusal is what is checked.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

pytest.importorskip("power_grid_model_io")
pp = pytest.importorskip("pandapower")

from feedbackopt import grid  # noqa: E402
from feedbackopt.errors import InvalidArgumentError  # noqa: E402

try:  # the shared list of covered nets ([GRID-PP]); the fallback is a smaller list of our own
    from grid_nets import INFO, build_net

    NAMES = list(INFO)

    def _large(name: str) -> bool:
        """Slow: the large nets and every SimBench net but one (the daily suite stays short)."""
        return INFO[name].large or (INFO[name].family.startswith("simbench")
                                    and name != "1-LV-rural1--0-sw")

except ImportError:  # pragma: no cover - used only until tests/grid_nets.py exists
    import pandapower.networks as pn

    def _with_pv(net: Any, buses: list[int], p: float) -> Any:
        for b in buses:
            pp.create_sgen(net, b, p_mw=p, q_mvar=0.0, sn_mva=1.2 * p)
        return net

    def _unscaled(net: Any) -> Any:
        net.sgen["scaling"] = 1.0
        return net

    def _simbench(code: str) -> Callable[[], Any]:
        def make() -> Any:
            sb = pytest.importorskip("simbench")
            return sb.get_simbench_net(code)
        return make

    _OWN: dict[str, Callable[[], Any]] = {
        "1-LV-rural1--0-sw": _simbench("1-LV-rural1--0-sw"),
        "1-MV-rural--0-sw": _simbench("1-MV-rural--0-sw"),
        "1-MV-urban--0-sw": _simbench("1-MV-urban--0-sw"),
        "cigre_lv+pv": lambda: _with_pv(pn.create_cigre_network_lv(), [5, 10, 15, 20, 30, 40], 0.03),
        "cigre_mv_pv_wind": lambda: pn.create_cigre_network_mv(with_der="pv_wind"),
        "cigre_mv_all": lambda: pn.create_cigre_network_mv(with_der="all"),
        # its sgens have scaling 0 (the load case); the shared list covers that field
        "mv_oberrhein": lambda: _unscaled(pn.mv_oberrhein()),
        "case33bw+pv": lambda: _with_pv(pn.case33bw(), [17, 21, 24, 32], 0.3),
        "example_simple": pn.example_simple,
    }
    NAMES = list(_OWN)

    def build_net(name: str) -> Any:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return _OWN[name]()

    def _large(name: str) -> bool:
        return name.startswith("1-MV")


#: what power-grid-model cannot model, by pandapower table
REFUSED_TABLES = ("gen", "xward", "impedance", "dcline")


def _params(names: list[str]) -> list[Any]:
    return [pytest.param(n, marks=pytest.mark.slow) if _large(n) else n for n in names]


def _build(name: str) -> Any:
    try:
        return build_net(name)
    except ValueError as exc:  # the shared list cannot build it (e.g. no load to put PV next to)
        pytest.skip(f"{name}: the covered-net list cannot build it: {exc}")


def _refused(net: Any) -> list[str]:
    return [t for t in REFUSED_TABLES
            if t in net and len(net[t]) and net[t]["in_service"].astype(bool).any()]


def _setpoints(plant: grid.GridPlant) -> np.ndarray:
    """A loaded operating point: 80 % of the available P, reactive power of both signs."""
    m = plant.n_units
    g = plant.units
    p = 0.8 * g["p_max"].to_numpy(dtype=float)
    s = g["s_inv"].to_numpy(dtype=float)
    s = np.where(np.isfinite(s), s, np.abs(p))
    q = 0.2 * np.sqrt(np.maximum(s**2 - p**2, 0.0)) * np.where(np.arange(m) % 2 == 0, 1.0, -1.0)
    return np.concatenate([p, q]) / plant.unit_scale


def _plant(net: Any, engine: str) -> grid.GridPlant:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return grid.GridPlant(net, engine=engine, phases=1)  # the balanced model of every net


def _first_difference(a: list[str], b: list[str]) -> str:
    only_a = [k for k in a if k not in set(b)]
    only_b = [k for k in b if k not in set(a)]
    return (f"power-grid-model: {len(a)} outputs, pandapower: {len(b)}; only on "
            f"power-grid-model: {only_a[:5]}, only on pandapower: {only_b[:5]}")


@pytest.mark.parametrize("name", _params(NAMES))
def test_engines_agree(name: str) -> None:
    net = _build(name)
    refused = _refused(net)
    if refused:
        with pytest.raises(InvalidArgumentError, match=rf"'({'|'.join(refused)})'.*engine='pandapower'"):
            _plant(net, "power-grid-model")
        assert _plant(build_net(name), "pandapower").n_units > 0  # the engine that can runs it
        return
    a = _plant(net, "power-grid-model")
    b = _plant(build_net(name), "pandapower")
    assert a.n_units == b.n_units
    np.testing.assert_allclose(a.units["p_max"], b.units["p_max"])
    u = _setpoints(a)
    ya, yb = a.apply(u), b.apply(u)
    da, db = a.description, b.description
    # the same outputs in the same order: buses fused by closed bus-bus switches are one
    # output on both engines (pandapower fuses them, power-grid-model joins them by links),
    # de-energized buses and branches are left out on both, three-winding transformers
    # come after the two-winding ones on both
    assert da.bus_labels == db.bus_labels, _first_difference(da.bus_labels, db.bus_labels)
    assert da.line_labels == db.line_labels, _first_difference(da.line_labels, db.line_labels)
    assert da.transformer_labels == db.transformer_labels, _first_difference(
        da.transformer_labels, db.transformer_labels)
    # the same limits (a fused bus: the tighter band of its group, on both)
    for field in ("v_min", "v_max", "line_max_loading", "transformer_max_loading"):
        np.testing.assert_allclose(getattr(da, field), getattr(db, field), err_msg=field)
    # measured at these set-points: voltages within 3.2e-6 pu (mv_oberrhein), line loadings
    # within 2.0e-6; with power-grid-model's source at 1e12 VA (before a68b3e2) the voltages of
    # a SimBench MVLV net were 3e-5 pu apart
    for part, sl, tol in (("bus", a.voltage_slice, 1e-5), ("line", a.line_slice, 1e-5),
                          ("transformer", a.transformer_slice, 1e-3)):
        if ya[sl].size:
            k = int(np.argmax(np.abs(ya[sl] - yb[sl])))
            diff = abs(ya[sl][k] - yb[sl][k])
            assert diff < tol, f"{name}: {part} output {k} differs by {diff:.2e}"
    assert np.all(np.isfinite(ya))
    # the two analytic sensitivities, each from its own engine's model and Jacobian, agree
    # row by row (measured: within 1.8e-4 of each block's largest entry, at most on
    # simple_mv_open_ring_net+pv and 1-MV-urban; power-grid-model's
    # source is a 1e15 VA source and its fused buses hang on links); the dense dy/du of the
    # MVLV "all" nets (thousands of buses) is left to the FD test's factorized columns
    if a.n_buses <= 1000:
        ja, jb = a.output_jacobian(u), b.output_jacobian(u)
        for part, sl in (("voltage", a.voltage_slice), ("line", a.line_slice),
                         ("transformer", a.transformer_slice)):
            if ja[sl].size:
                err = np.abs(ja[sl] - jb[sl]).max() / np.abs(jb[sl]).max()
                assert err < 1e-3, f"{name}: {part} sensitivities differ by {err:.2e} (relative)"


def _fd_columns(plant: grid.GridPlant, k: int = 8) -> np.ndarray:
    n = plant.n_inputs
    if n <= 2 * k:
        return np.arange(n)
    m = plant.n_units
    take = np.linspace(0, m - 1, k // 2).round().astype(int)
    return np.concatenate([take, m + take])


#: nets where a difference quotient cannot reach 1e-4, and why (left open, not hidden)
FD_KNOWN = {
    "ieee_european_lv+pv": "line 895 carries 4e-5 of its rating, where |I| is sharply "
                           "curved (curvature |I'|^2/|I|): this check's fixed candidate steps "
                           "leave 2.5 % there (1.1e-4 of the block's largest entry); the "
                           "coverage walk's FD check (tests/grid_nets.fd_check), which cuts "
                           "the step where a loading moves by more than 0.1 % of itself and "
                           "differences each line's worse end, passes on this net on both "
                           "engines",
}


def _fd_params(names: list[str]) -> list[Any]:
    out = []
    for p in _params(names):
        name = p if isinstance(p, str) else p.values[0]
        if name in FD_KNOWN:
            marks = [pytest.mark.xfail(reason=FD_KNOWN[name], strict=False)]
            if not isinstance(p, str):
                marks += list(p.marks)
            p = pytest.param(name, marks=marks)
        out.append(p)
    return out


@pytest.mark.parametrize("name", _fd_params(NAMES))
def test_sensitivity_matches_finite_differences_through_power_grid_model(name: str) -> None:
    net = _build(name)
    if _refused(net):
        pytest.skip(f"power-grid-model cannot model {_refused(net)} (checked in test_engines_agree)")
    plant = _plant(net, "power-grid-model")
    u = _setpoints(plant)
    cols = _fd_columns(plant)
    if _large(name):  # the columns from one factorization, not the dense dy/du
        fl = plant.factorized_linearization(u)
        jac = np.zeros((plant.n_outputs, plant.n_inputs))
        for c in cols:
            e = np.zeros(plant.n_inputs)
            e[c] = 1.0
            jac[:, c] = fl.matvec(e)
    else:
        jac = plant.output_jacobian(u)
    # the steps: large enough that the outputs move well above the solution's own error
    # (power-grid-model's voltages are exact to about 1e-10 pu where links and the stiff
    # source meet): 5e-6 pu on the voltages, 2e-5 on the transformer loadings (their
    # sensitivity is small), at most the unit's rating
    size = np.tile(np.maximum(plant.units["s_inv"].fillna(plant.units["p_max"].abs())
                              .to_numpy(dtype=float), 1e3) / plant.unit_scale, 2)

    def fd(target: float, rows: slice) -> np.ndarray:
        scale = np.abs(jac[rows][:, cols]).max(axis=0)
        h = np.clip(target / np.maximum(scale, 1e-300), 1e-7 * size[cols], size[cols])
        ref = np.empty((plant.n_outputs, cols.size))
        for j, c in enumerate(cols):
            e = np.zeros_like(u)
            e[c] = h[j]
            ref[:, j] = (plant.apply(u + e) - plant.apply(u - e)) / (2 * h[j])
        return ref

    got = jac[:, cols]

    def best_of(rows: slice, steps: tuple[tuple[float, slice], ...]) -> np.ndarray:
        """Per column, the difference quotient (of several steps) closest to the analytic one.

        A large step beats the solution's noise on MV nets; a small one stays off the kink
        of max(from end, to end) where both ends are loaded alike and off the curvature of
        |I| where a branch carries almost nothing (LV). Each is a valid reference; a wrong
        analytic derivative misses all of them.
        """
        cands = [fd(target, scale_rows)[rows] for target, scale_rows in steps]
        errs = np.array([np.abs(got[rows] - c).max(axis=0) for c in cands])
        pick = np.argmin(errs, axis=0)
        return np.stack(cands)[pick, :, np.arange(cols.size)].T

    ref = fd(5e-6, plant.voltage_slice)
    if plant.n_lines:
        ref[plant.line_slice] = best_of(plant.line_slice, tuple(
            (t, plant.voltage_slice) for t in (5e-7, 5e-8, 5e-9)))
    if plant.n_transformers:
        ts = plant.transformer_slice
        ref[ts] = best_of(ts, ((2e-5, ts), (2e-6, ts)))
    plant.apply(u)
    for part, sl in (("voltage", plant.voltage_slice), ("line", plant.line_slice),
                     ("transformer", plant.transformer_slice)):
        if ref[sl].size == 0:
            continue
        scale = np.abs(ref[sl]).max()
        assert scale > 0, f"{name}: {part} outputs do not move"
        err = np.abs(got[sl] - ref[sl]).max() / scale
        assert err < 1e-4, f"{name}: {part} sensitivity off by {err:.2e} (relative)"

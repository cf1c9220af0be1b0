"""Export to grid-feedback-optimizer's JSON format: the file reads back to the same network."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest

from feedbackopt import grid
from feedbackopt.errors import InvalidTypeError
from feedbackopt.grid.io import _PEER_REQUIRED
from feedbackopt.grid.peer import _INT_FIELDS, as_grid_network, to_peer_dict

TABLES = ("buses", "lines", "transformers", "sources", "generators", "loads")


@pytest.fixture(scope="module")
def mv_net():  # type: ignore[no-untyped-def]
    """SimBench's 1-MV-rural--0-sw (loading it takes simbench about 12 s)."""
    sb = pytest.importorskip("simbench")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return sb.get_simbench_net("1-MV-rural--0-sw")


def test_peer_file_round_trip_keeps_every_table(tmp_path: Path) -> None:
    net = grid.example_network("lv_97bus")
    path = grid.to_peer_json(net, tmp_path / "lv.json")
    back = grid.read_peer_json(path)
    for table in TABLES:
        a, b = getattr(net, table), getattr(back, table)
        assert list(a.columns) == list(b.columns)
        np.testing.assert_array_equal(a.to_numpy(), b.to_numpy(), err_msg=table)


@pytest.mark.slow
def test_simbench_mv_net_exports_to_the_same_power_flow(tmp_path: Path, mv_net) -> None:  # type: ignore[no-untyped-def]
    net = mv_net
    ours = as_grid_network(net)
    # the two closed bus-bus switches are fused: 97 -> 95 buses; open switches cut 6 lines
    assert (ours.n_buses, ours.n_lines, ours.n_transformers, ours.n_generators) == (95, 93, 2, 102)
    with pytest.warns(UserWarning, match="sk = 1e\\+15 VA"):  # the ideal ext_grid's
        path = grid.to_peer_json(net, tmp_path / "mv.json", source_impedance=True)
    data = json.loads(path.read_text())
    # what the peer's pydantic models require is there, and its int fields are ints
    for ours_table, theirs in (("buses", "buses"), ("lines", "lines"),
                               ("transformers", "transformers"), ("sources", "sources"),
                               ("generators", "renew_gens"), ("loads", "loads")):
        assert len(data[theirs]) == len(getattr(ours, ours_table))
        for i, rec in enumerate(data[theirs]):
            assert rec["index"] == i
            assert set(_PEER_REQUIRED[theirs]) <= set(rec)
            for f in set(rec) & _INT_FIELDS:
                assert isinstance(rec[f], int), (theirs, f)
    back = grid.read_peer_json(path)
    a, b = grid.GridPlant(ours), grid.GridPlant(back)
    u = a.initial_input()
    rng = np.random.default_rng(3)
    u = u * rng.uniform(0.2, 1.0, size=u.size) + np.concatenate(
        [np.zeros(a.n_units), rng.uniform(-50, 50, a.n_units)])
    ya, yb = a.apply(u), b.apply(u)
    np.testing.assert_allclose(yb[a.voltage_slice], ya[a.voltage_slice], rtol=0, atol=1e-9)
    np.testing.assert_allclose(yb, ya, rtol=1e-9, atol=1e-12)
    assert 1.0 < ya[a.voltage_slice].max() < 1.06  # a real operating point, not all-flat


@pytest.mark.slow
def test_fusing_bus_switches_keeps_pandapowers_power_flow(mv_net) -> None:  # type: ignore[no-untyped-def]
    import copy

    import pandapower as pp

    from feedbackopt.grid.peer import _fuse_bus_switches

    net = copy.deepcopy(mv_net)
    fused = _fuse_bus_switches(net)
    assert len(fused.bus) == len(net.bus) - 2
    assert not ((fused.switch["et"] == "b") & fused.switch["closed"]).any()
    assert ((net.switch["et"] == "b") & net.switch["closed"]).sum() == 2  # the input is untouched
    pp.runpp(net, tolerance_mva=1e-10, numba=False)
    pp.runpp(fused, tolerance_mva=1e-10, numba=False)
    np.testing.assert_allclose(fused.res_bus["vm_pu"].to_numpy(),
                               net.res_bus.loc[fused.bus.index, "vm_pu"].to_numpy(), atol=1e-9)
    assert abs(fused.res_ext_grid["p_mw"].sum() - net.res_ext_grid["p_mw"].sum()) < 1e-9


def test_source_impedance_is_written_for_us_and_said_to_be_ignored_by_the_peer() -> None:
    net = grid.example_network("simple_example")
    assert "sk" not in to_peer_dict(net)["sources"][0]  # the defaults: nothing to say
    net.sources["sk"] = 1e8
    with pytest.warns(UserWarning, match=r"sources\[0\]: sk = 1e\+08 VA.*ignores them"):
        data = to_peer_dict(net)
    assert data["sources"][0]["sk"] == 1e8 and data["sources"][0]["rx_ratio"] == 0.1
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert "sk" not in to_peer_dict(net, source_impedance=False)["sources"][0]


def test_export_of_a_plant_and_bad_input(tmp_path: Path) -> None:
    plant = grid.GridPlant(grid.example_network("simple_example_with_transformer"))
    data = to_peer_dict(plant)
    assert data["transformers"][0]["tap_max"] == 9 and data["renew_gens"][0]["s_inv"] == 6e4
    with pytest.raises(InvalidTypeError, match="GridNetwork, a GridPlant or a pandapower net"):
        grid.to_peer_json(42, tmp_path / "x.json")
    with pytest.raises(InvalidTypeError, match="path must be"):
        grid.to_peer_json(plant, 3)  # type: ignore[arg-type]

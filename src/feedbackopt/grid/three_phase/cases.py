"""Three-phase study cases: the IEEE European LV feeder with single-phase PV."""

from __future__ import annotations

from typing import Any

from ..._validation import check_int, check_positive
from ...errors import InvalidArgumentError, require_module

__all__ = ["european_lv_with_pv"]


def european_lv_with_pv(*, scenario: str = "off_peak_1", n_pv: int = 24, pv_kw: float = 3.0,
                        phase: str = "a", sizing: float = 1.2, source_vm_pu: float = 1.0) -> Any:
    """``pandapower.networks.ieee_european_lv_asymmetric`` with single-phase PV at houses.

    A PV inverter of ``pv_kw`` (kW, at full sun) and rating ``sizing * pv_kw`` (kVA) is
    added as an ``asymmetric_sgen`` on ``phase`` at every other house (the buses of
    ``net.asymmetric_load``), ``n_pv`` of them. The defaults put 72 kW on phase a at
    light load: at full output phase a rises above 1.05 pu and the VUF above 2 %.

    Parameters
    ----------
    scenario : str
        pandapower's scenario (``"off_peak_1"``, ``"on_peak_566"``, ``"off_peak_1440"``).
    n_pv : int
        Number of PV inverters (at most 27 at every other house of the 55).
    pv_kw : float
        Available PV power of each (kW).
    phase : {"a", "b", "c"}
        The phase they are on.
    sizing : float
        Inverter rating over ``pv_kw`` (>= 1; the room for reactive power).
    source_vm_pu : float
        Voltage of the external grid (pu); pandapower's scenario has 1.05.

    Returns
    -------
    pandapowerNet
    """
    require_module("pandapower", "grid")
    import pandapower as pp
    import pandapower.networks as pn

    if phase not in ("a", "b", "c"):
        raise InvalidArgumentError(f"phase {phase!r} does not exist: phases are 'a', 'b', 'c'")
    n_pv = check_int(n_pv, "n_pv")
    pv_kw = check_positive(pv_kw, "pv_kw")
    if sizing < 1:
        raise InvalidArgumentError(f"sizing must be >= 1, got {sizing!r}")
    net = pn.ieee_european_lv_asymmetric(scenario)
    houses = net.asymmetric_load.index[::2]
    if not 0 < n_pv <= houses.size:
        raise InvalidArgumentError(f"n_pv must be in 1..{houses.size}, got {n_pv}")
    net.ext_grid["vm_pu"] = float(source_vm_pu)
    for i in houses[:n_pv]:
        kwargs = {f"p_{c}_mw": (pv_kw / 1e3 if c == phase else 0.0) for c in "abc"}
        pp.create_asymmetric_sgen(net, int(net.asymmetric_load.at[i, "bus"]),
                                  sn_mva=sizing * pv_kw / 1e3, name=f"PV{i}", **kwargs)
    return net


def small_unbalanced_feeder() -> Any:
    """A small unbalanced LV feeder with zero-sequence data: the fast parity case.

    A 20 kV external grid, a 0.4 MVA Dyn transformer and seven 0.4 kV buses (a main
    line with one branch) of four-wire cables with capacitance; unbalanced
    household loads, two single-phase PV inverters (phases a and c, an
    ``asymmetric_sgen`` each) and one balanced three-phase PV ``sgen``.

    Returns
    -------
    pandapowerNet
    """
    require_module("pandapower", "grid")
    import pandapower as pp

    net = pp.create_empty_network(sn_mva=1.0)
    hv = pp.create_bus(net, 20.0, name="HV")
    lv = [pp.create_bus(net, 0.4, name=f"LV{i}") for i in range(7)]
    pp.create_ext_grid(net, hv, vm_pu=1.02, s_sc_max_mva=1000.0, rx_max=0.1, x0x_max=1.0,
                       r0x0_max=0.1)
    pp.create_transformer_from_parameters(
        net, hv, lv[0], sn_mva=0.4, vn_hv_kv=20.0, vn_lv_kv=0.4, vkr_percent=1.1,
        vk_percent=4.0, pfe_kw=0.0, i0_percent=0.0, shift_degree=150.0, vector_group="Dyn",
        vk0_percent=4.0, vkr0_percent=1.1, mag0_percent=100.0, mag0_rx=0.0,
        si0_hv_partial=0.9)
    cable = {"r_ohm_per_km": 0.206, "x_ohm_per_km": 0.080, "c_nf_per_km": 210.0,
             "r0_ohm_per_km": 0.824, "x0_ohm_per_km": 0.320, "c0_nf_per_km": 120.0,
             "max_i_ka": 0.27}
    for f, t, km in ((0, 1, 0.08), (1, 2, 0.06), (2, 3, 0.07), (3, 4, 0.05), (2, 5, 0.09),
                     (5, 6, 0.04)):
        pp.create_line_from_parameters(net, lv[f], lv[t], km, **cable)
    for b, (pa, pb, pc) in zip(lv[1:], ((4.0, 1.0, 2.0), (0.5, 3.5, 1.0), (2.0, 2.0, 6.0),
                                        (1.0, 0.0, 3.0), (5.0, 1.5, 0.5), (0.0, 2.5, 1.0)),
                               strict=True):
        pp.create_asymmetric_load(net, b, p_a_mw=pa / 1e3, p_b_mw=pb / 1e3, p_c_mw=pc / 1e3,
                                  q_a_mvar=0.3 * pa / 1e3, q_b_mvar=0.3 * pb / 1e3,
                                  q_c_mvar=0.3 * pc / 1e3)
    pp.create_asymmetric_sgen(net, lv[4], p_a_mw=0.008, q_a_mvar=0.001, sn_mva=0.010, name="PVa")
    pp.create_asymmetric_sgen(net, lv[6], p_c_mw=0.006, sn_mva=0.008, name="PVc")
    pp.create_sgen(net, lv[3], p_mw=0.009, q_mvar=0.0, sn_mva=0.012, name="PV3ph")
    return net

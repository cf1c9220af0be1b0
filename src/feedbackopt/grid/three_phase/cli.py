"""``feedbackopt grid NET --day`` on an unbalanced net: the three-phase day, printed.

Called by :mod:`feedbackopt.grid.cli` when NET is a three-phase case (``european-lv-pv``:
:func:`~feedbackopt.grid.three_phase.cases.european_lv_with_pv`) or a pandapower net with
asymmetric elements.
"""

from __future__ import annotations

import argparse
import json
from typing import Any

from ...errors import InvalidArgumentError

__all__ = ["CASES", "run_three_phase_day", "three_phase_network"]

#: the three-phase cases the CLI knows by name
CASES = {"european-lv-pv": "the IEEE European LV feeder with 24 single-phase PV (phase a)"}


def three_phase_network(network: Any) -> Any:
    """The pandapower net for NET if it is a three-phase case or has asymmetric elements.

    Parameters
    ----------
    network : str or object
        The CLI's NET argument.

    Returns
    -------
    pandapowerNet or None
        None for a balanced net (the balanced day runs it) and for SimBench codes.
    """
    if not isinstance(network, str):
        return None
    if network == "european-lv-pv":
        from .cases import european_lv_with_pv

        return european_lv_with_pv(scenario="on_peak_566")
    if network.endswith(".json") or network.startswith("ieee_european"):
        from ..io import load_network
        from .spec import has_asymmetric_elements

        try:
            net = load_network(network)
        except Exception:  # noqa: BLE001 - the balanced path reports it
            return None
        return net if has_asymmetric_elements(net) else None
    return None


def run_three_phase_day(net: Any, args: argparse.Namespace) -> int:
    """Run the three strategies over the day and print one line each (or one JSON object).

    Parameters
    ----------
    net : pandapowerNet
        The net (with controllable single-phase or balanced PV).
    args : argparse.Namespace
        ``feedbackopt grid``'s arguments (``--intervals``, ``--steps-per-interval``,
        ``--step-size``, ``--v-min``, ``--v-max``, ``--profile``, ``--json``).

    Returns
    -------
    int
        0.
    """
    import warnings

    from ..day import simbench_day, synthetic_day
    from .day import THREE_PHASE_STRATEGIES, day_table, simulate_three_phase_day
    from .plant import ThreePhaseGridPlant

    profile = args.profile or "synthetic"
    if profile == "synthetic":
        prof = synthetic_day(int(args.intervals or 96))
    elif profile.startswith("simbench"):
        parts = profile.split(":")
        prof = simbench_day(parts[1] if len(parts) > 1 and parts[1] else "1-LV-rural1--0-sw",
                            int(parts[2]) if len(parts) > 2 else 172)
    else:
        raise InvalidArgumentError(
            f"--profile must be 'synthetic' or 'simbench[:GRID_CODE[:DAY]]', got {profile!r}")
    step = args.step_size if isinstance(args.step_size, float) else 0.5
    v_min = 0.95 if args.v_min is None else float(args.v_min)
    v_max = 1.05 if args.v_max is None else float(args.v_max)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        plant = ThreePhaseGridPlant(net)
        days = [simulate_three_phase_day(plant, s, profile=prof,
                                         steps_per_interval=int(args.steps_per_interval or 5),
                                         step_size=step, v_min=v_min, v_max=v_max)
                for s in THREE_PHASE_STRATEGIES]
    rows = day_table(days, v_min=v_min, v_max=v_max)
    name = args.network if isinstance(args.network, str) else "net"
    if args.json:
        print(json.dumps({"network": name, "model": "three-phase", "intervals": len(prof),
                          "strategies": rows}))
        return 0
    print(f"{name} (three-phase, {plant.n_units} channels): a day in {len(prof)} intervals, "
          f"band {v_min:g}..{v_max:g} pu, VUF <= 2 %")
    for r in rows:
        print(f"  {r['strategy']:>18}: curtailed {r['curtailed_kwh']:.1f} kWh, reactive "
              f"{r['reactive_kvarh']:.1f} kvarh, out of band a/b/c {r['out_of_band_h_a']:.2f}/"
              f"{r['out_of_band_h_b']:.2f}/{r['out_of_band_h_c']:.2f} h, VUF max "
              f"{100 * r['vuf_max']:.2f} % ({r['vuf_over_h']:.2f} h over 2 %)")
    return 0

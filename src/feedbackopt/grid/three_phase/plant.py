"""The three-phase grid plant: per-phase set-points in, phase voltages, loadings and VUF out."""

from __future__ import annotations

import os
import warnings
from collections.abc import Callable
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..._text import plural
from ..._validation import as_vector
from ...errors import InvalidArgumentError, PlantError
from ..plant import GridPlant
from .engine import make_three_phase_engine
from .linearization import ThreePhaseLinearization
from .spec import PHASES

FloatArray = NDArray[np.float64]

__all__ = ["ThreePhaseGridPlant"]


class ThreePhaseGridPlant(GridPlant):
    """An unbalanced distribution grid as a feedback-optimization plant, phase by phase.

    ``GridPlant(net)`` returns one for a pandapower net with in-service
    ``asymmetric_load`` or ``asymmetric_sgen``, and ``GridPlant(net, phases=3)`` for
    any pandapower net with zero-sequence data.

    Parameters
    ----------
    network : pandapowerNet
        The net (zero-sequence data on lines, transformers and, for pandapower, the
        external grid).
    phases : {3, None}
        3 (or None: decided by the net, here three-phase).
    engine : {"power-grid-model", "pandapower"}
        power-grid-model's ``calculate_power_flow(symmetric=False)`` (the default), or
        pandapower's ``runpp_3ph`` (slow; the parity check).
    power_unit : {"kW", "W", "MW"}
        Unit of the set-points.
    units : list of tuple, optional
        Controlled units, ``(element, index)`` or ``(element, index, phases)``, element
        ``"asymmetric_sgen"`` or ``"sgen"`` (default: all in service). A single-phase
        unit is one input channel on its phase; a balanced ``sgen`` is one channel split
        equally over the phases unless its phases are named (``"abc"``: one channel
        per phase).
    losses, source_power : bool
        Outputs of the balanced plant only: True is an error naming ``phases=1``.
    **engine_options
        ``tolerance``, ``max_iterations`` (for pandapower also ``numba``).

    Attributes
    ----------
    n_units : int
        Number of input channels (one per unit and controlled phase).
    n_inputs : int
        ``2 n_units``: ``u = [p_1 .. p_m, q_1 .. q_m]`` per channel, in ``power_unit``.
    n_outputs : int
        ``3 n_buses + 3 n_lines + 3 n_transformers + n_buses``: ``y = [|V| per (bus,
        phase), line loading per (line, phase), transformer loading per (transformer,
        phase), VUF per bus]`` (pu, fractions; bus-major, phases a, b, c).
    units : pandas.DataFrame
        One row per channel: ``bus``, ``phase``, ``element``, ``index``, limits and costs
        (SI units), as :func:`~feedbackopt.grid.capability_set` reads them.
    """

    phases = 3
    engine: Any  # a three-phase engine (engine.py), not the balanced Engine protocol
    last_result: Any

    def __init__(self, network: Any, *, phases: int | None = 3, engine: str = "power-grid-model",
                 power_unit: Literal["kW", "W", "MW"] = "kW", units: list[Any] | None = None,
                 losses: bool = False, source_power: bool = False,
                 **engine_options: Any) -> None:
        scales = {"W": 1.0, "kW": 1e3, "MW": 1e6}
        if power_unit not in scales:
            raise InvalidArgumentError(
                f"power_unit must be 'W', 'kW' or 'MW', got {power_unit!r}")
        if phases not in (None, 3):
            raise InvalidArgumentError(f"phases must be 3 here, got {phases!r}")
        if losses or source_power:
            raise InvalidArgumentError(
                "losses and source_power are outputs of the balanced plant only (phases=1)")
        if isinstance(network, (str, os.PathLike)):
            raise InvalidArgumentError(
                f"network must be a pandapower net, got the {type(network).__name__} "
                f"{str(network)!r}: load it first")
        self.power_unit = power_unit
        self.unit_scale = scales[power_unit]
        self.engine = make_three_phase_engine(network, engine, units=units, **engine_options)
        self.engine_name = engine
        self.with_losses = False
        self.with_source_power = False
        self.with_line_ends = False
        e = self.engine
        self.network = network
        self.units = e.spec.units.copy()
        self.n_units = int(e.n_units)
        self.n_inputs = 2 * self.n_units
        lim = e.limits()
        self.bus_labels = e.bus_labels
        self.line_labels = e.line_labels
        self.transformer_labels = e.transformer_labels
        self.n_buses, self.n_lines = len(self.bus_labels), len(self.line_labels)
        self.n_transformers = len(self.transformer_labels)
        self.v_min = np.repeat(lim["v_min"], 3)
        self.v_max = np.repeat(lim["v_max"], 3)
        self.line_max_loading = np.repeat(lim["line_max_loading"], 3)
        self.transformer_max_loading = np.repeat(lim["transformer_max_loading"], 3)
        self.n_outputs = 4 * self.n_buses + 3 * (self.n_lines + self.n_transformers)
        self._u: FloatArray | None = None
        self._y: FloatArray | None = None
        self._jac: FloatArray | None = None
        self._lin: ThreePhaseLinearization | None = None
        self.last_result = None
        if e.notes:
            warnings.warn(f"{engine} engine (three-phase): " + "; ".join(e.notes)
                          + " (see GridPlant.describe())", UserWarning, stacklevel=3)

    # -- description ------------------------------------------------------------------------
    def describe(self) -> str:
        """Which model the plant uses, what it controls and measures, in words.

        Returns
        -------
        str
        """
        single = int(sum(len(p) == 1 for p in self.units["phase"]))
        lines = [f"three-phase (unbalanced) model on the {self.engine_name} engine: "
                 f"{plural(self.n_units, 'input channel')} ({single} single-phase, "
                 f"{self.n_units - single} balanced; {self.n_inputs} inputs in "
                 f"{self.power_unit} and {self.power_unit[:-1]}var), {self.n_outputs} outputs: "
                 f"{3 * self.n_buses} phase voltages of {self.n_buses} buses, "
                 f"{3 * self.n_lines} line and {3 * self.n_transformers} transformer phase "
                 f"loadings, {self.n_buses} voltage-unbalance factors (VUF = |V2|/|V1|)"]
        lines += [f"- {note}" for note in self.engine.notes]
        return "\n".join(lines)

    @property
    def voltage_slice(self) -> slice:
        """Where the phase voltages are in ``y`` (bus-major: a, b, c of each bus)."""
        return slice(0, 3 * self.n_buses)

    @property
    def line_slice(self) -> slice:
        """Where the per-phase line loadings are in ``y``."""
        return slice(3 * self.n_buses, 3 * (self.n_buses + self.n_lines))

    @property
    def transformer_slice(self) -> slice:
        """Where the per-phase transformer loadings are in ``y``."""
        start = 3 * (self.n_buses + self.n_lines)
        return slice(start, start + 3 * self.n_transformers)

    @property
    def vuf_slice(self) -> slice:
        """Where the voltage-unbalance factors (one per bus) are in ``y``."""
        return slice(self.n_outputs - self.n_buses, self.n_outputs)

    @property
    def losses_index(self) -> int | None:
        """None: the three-phase plant has no losses output."""
        return None

    @property
    def source_power_slice(self) -> slice | None:
        """None: the three-phase plant has no source-power output."""
        return None

    def output_names(self) -> list[str]:
        """``vm[bus.a]``, ``line_loading[line.a]``, ..., ``vuf[bus]``."""
        names = [f"vm[{b}.{p}]" for b in self.bus_labels for p in PHASES]
        names += [f"line_loading[{i}.{p}]" for i in self.line_labels for p in PHASES]
        names += [f"transformer_loading[{i}.{p}]" for i in self.transformer_labels
                  for p in PHASES]
        names += [f"vuf[{b}]" for b in self.bus_labels]
        return names

    def input_names(self) -> list[str]:
        """``p[k.phase]`` and ``q[k.phase]`` per channel."""
        tags = [f"{k}.{ph}" for k, ph in enumerate(self.units["phase"])]
        return [f"p[{t}]" for t in tags] + [f"q[{t}]" for t in tags]

    # -- the plant protocol -----------------------------------------------------------------
    def apply(self, u: FloatArray) -> FloatArray:
        """Apply the channel set-points ``u`` and return the measured ``y`` (one power flow).

        Raises
        ------
        ShapeError, NonFiniteError
            If ``u`` is not a finite vector of shape ``(n_inputs,)``.
        PlantError
            If the power flow does not converge.
        """
        u = as_vector(u, "u", size=self.n_inputs)
        m = self.n_units
        us = u * self.unit_scale
        try:
            res = self.engine.solve(us[:m], us[m:])
        except PlantError:
            self._u = self._y = self._jac = None
            self._lin = None
            raise
        self.last_result = res
        y = res.outputs()
        self._u, self._y, self._jac, self._lin = u.copy(), y, None, None
        return y.copy()

    def _linearization(self, u: ArrayLike) -> ThreePhaseLinearization:
        u = as_vector(u, "u", size=self.n_inputs)
        self._solved_at(u)
        if self._lin is None:
            self._lin = self.engine.linearization(input_scale=self.unit_scale)
        assert self._lin is not None
        return self._lin

    def output_jacobian(self, u: ArrayLike) -> FloatArray:
        """The analytic ``dy/du`` (n_outputs, n_inputs) at ``u`` (one sparse LU)."""
        if self._jac is None or self._u is None or not np.array_equal(self._u, np.asarray(u)):
            self._jac = self._linearization(u).dense()
        return self._jac

    def factorized_linearization(self, u: ArrayLike) -> ThreePhaseLinearization:  # type: ignore[override]
        """The :class:`ThreePhaseLinearization` at ``u``: rows and products of ``dy/du``."""
        return self._linearization(u)

    @property
    def jacobian(self) -> Callable[[FloatArray], FloatArray]:
        """``u -> dy/du``, the analytic sensitivity at the current operating point."""
        return self.output_jacobian

    def set_loads(self, p: ArrayLike, q: ArrayLike) -> None:
        """Set the per-phase loads of ``net.asymmetric_load`` (W, var; shape ``(n, 3)``)."""
        self.engine.set_loads(np.asarray(p, dtype=float), np.asarray(q, dtype=float))
        self._u = self._y = self._jac = None
        self._lin = None

    def phase_voltages(self, y: ArrayLike) -> FloatArray:
        """The phase voltages ``(n_buses, 3)`` of an output vector ``y``."""
        y = np.asarray(y, dtype=float)
        return y[self.voltage_slice].reshape(self.n_buses, 3)

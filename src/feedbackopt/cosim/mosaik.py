"""A mosaik simulator around any feedbackopt controller (mosaik API 3).

The controller is one entity of the model ``Controller``. Its inputs are the
measured outputs ``y``, one mosaik attribute per label; its outputs are the
set-points ``u``, one attribute per label. Every ``step_size`` the simulator takes
one controller step (the paper's eq. (6)-(7) for
:class:`~feedbackopt.ProjectedGradient`): ``u_{k+1} = controller(u_k, y_k)`` from
the measurement ``y_k`` that the other simulators produced with ``u_k``.

Run it in-process (``{"python": "feedbackopt.cosim.mosaik:ControllerSimulator"}``,
the controller passed as an object) or as its own process
(``python -m feedbackopt.cosim HOST:PORT``, the controller built by a factory
named ``"module:function"``); see the docs page "Running online".
"""

from __future__ import annotations

import importlib
import logging
import math
from collections.abc import Mapping, Sequence
from typing import Any, cast

import mosaik_api_v3
import numpy as np
from mosaik_api_v3.types import Meta
from numpy.typing import ArrayLike, NDArray

from ..controllers import Controller
from ..errors import FeedbackOptError, InvalidArgumentError, InvalidTypeError

FloatArray = NDArray[np.float64]

__all__ = ["ControllerSimulator", "MODEL", "controller_meta"]

_log = logging.getLogger(__name__)

#: the name of the simulator's one model
MODEL = "Controller"


def controller_meta(inputs: Sequence[str], outputs: Sequence[str]) -> Meta:
    """The mosaik meta of a controller whose inputs and outputs have these labels.

    Parameters
    ----------
    inputs : sequence of str
        Labels of the measured outputs ``y`` (the entity's input attributes).
    outputs : sequence of str
        Labels of the set-points ``u`` (the entity's output attributes).

    Returns
    -------
    dict
        ``{"api_version": "3.0", "type": "time-based", "models": {"Controller": ...},
        "extra_methods": ["get_history"]}`` with every label an attribute.
    """
    return cast(Meta, {
        "api_version": "3.0",
        "type": "time-based",
        "models": {
            MODEL: {
                "public": True,
                "params": [],
                "attrs": list(inputs) + list(outputs),
            },
        },
        "extra_methods": ["get_history"],
    })


def _labels(value: Any, name: str) -> list[str]:
    if isinstance(value, str) or not isinstance(value, Sequence):
        raise InvalidArgumentError(f"{name} must be a list of str labels, got {value!r}")
    labels = list(value)
    for i, lab in enumerate(labels):
        if not isinstance(lab, str) or not lab:
            raise InvalidArgumentError(f"{name}[{i}] must be a non-empty str, got {lab!r}")
    if len(set(labels)) != len(labels):
        dup = next(lab for lab in labels if labels.count(lab) > 1)
        raise InvalidArgumentError(f"{name} lists the label {dup!r} twice")
    return labels


def _scales(value: Mapping[str, float] | None, labels: list[str], name: str) -> FloatArray:
    out = np.ones(len(labels))
    if value is None:
        return out
    if not isinstance(value, Mapping):
        raise InvalidArgumentError(f"{name} must be a mapping label -> factor, got {value!r}")
    where = {lab: i for i, lab in enumerate(labels)}
    for lab, factor in value.items():
        if lab not in where:
            raise InvalidArgumentError(f"{name} names {lab!r}, which is not one of the labels")
        f = float(factor)
        if not math.isfinite(f) or f == 0.0:
            raise InvalidArgumentError(f"{name}[{lab!r}] must be finite and nonzero, got {factor!r}")
        out[where[lab]] = f
    return out


def _from_factory(factory: str, args: Mapping[str, Any] | None) -> tuple[Any, Any]:
    module, _, func = factory.partition(":")
    if not module or not func:
        raise InvalidArgumentError(f"factory must be 'module:function', got {factory!r}")
    try:
        make = getattr(importlib.import_module(module), func)
    except (ImportError, AttributeError) as exc:
        raise InvalidArgumentError(f"factory {factory!r} cannot be imported: {exc}") from exc
    built = make(**dict(args or {}))
    if not (isinstance(built, tuple) and len(built) == 2):
        raise InvalidTypeError(f"factory {factory!r} must return (controller, u0), got "
                               f"{type(built).__name__}")
    return built


class ControllerSimulator(mosaik_api_v3.Simulator):
    """A mosaik simulator whose one entity runs a feedbackopt controller.

    Parameters are given to ``world.start(...)`` (mosaik passes them to :meth:`init`):

    * ``step_size`` (int): the controller's period in mosaik time steps;
    * ``inputs`` (list of str): labels of the measurements ``y``, in the order of the
      controller's problem; ``outputs`` (list of str): labels of ``u``, likewise;
    * either ``controller`` (a :class:`~feedbackopt.Controller`, in-process only) and
      ``u0``, or ``factory`` (``"module:function"``) and ``factory_args``: the
      function returns ``(controller, u0)`` (for a simulator in its own process);
    * ``input_scale`` / ``output_scale`` (mapping label -> factor, optional): a
      measurement is ``factor * value received`` (e.g. 0.01 for a loading in percent)
      and a set-point sent is ``factor * u``.

    The controller must have its sensitivity (``sensitivity=...`` or a ``bind(plant)``
    to a model of the plant) before the run. The entity holds ``u0`` until it has a
    complete finite measurement; a step whose controller raises, or whose
    measurement is incomplete or non-finite, holds the last set-point and is counted
    (``get_history()["held"]``). The simulator never sends a non-finite set-point.
    """

    def __init__(self) -> None:
        super().__init__(controller_meta([], []))
        self._controller: Controller | None = None
        self._eid: str | None = None
        self._u = np.zeros(0)
        self._history: dict[str, list[Any]] = {"time": [], "u": [], "y": [], "residual": [],
                                               "held": []}

    def init(self, sid: str, time_resolution: float = 1.0, *, step_size: int = 1,  # type: ignore[override]
             inputs: Sequence[str] = (), outputs: Sequence[str] = (),
             controller: Controller | None = None, u0: ArrayLike | None = None,
             factory: str | None = None, factory_args: Mapping[str, Any] | None = None,
             input_scale: Mapping[str, float] | None = None,
             output_scale: Mapping[str, float] | None = None) -> Meta:
        """Set the controller up and declare its attributes (called by mosaik)."""
        if isinstance(step_size, bool) or not isinstance(step_size, int) or step_size < 1:
            raise InvalidArgumentError(f"step_size must be an int >= 1, got {step_size!r}")
        self.sid = sid
        self.step_size = step_size
        self.inputs = _labels(inputs, "inputs")
        self.outputs = _labels(outputs, "outputs")
        if set(self.inputs) & set(self.outputs):
            raise InvalidArgumentError("a label cannot be both an input and an output: "
                                       f"{sorted(set(self.inputs) & set(self.outputs))}")
        if (controller is None) == (factory is None):
            raise InvalidArgumentError("give either controller= (in-process) or factory= "
                                       "('module:function' returning (controller, u0))")
        if factory is not None:
            controller, u0 = _from_factory(factory, factory_args)
        if not isinstance(controller, Controller):
            raise InvalidTypeError(f"controller must be a feedbackopt Controller, got "
                                   f"{type(controller).__name__}")
        problem = controller.problem
        if len(self.inputs) != problem.n_outputs:
            raise InvalidArgumentError(f"inputs has {len(self.inputs)} labels, the controller's "
                                       f"problem {problem.n_outputs} outputs")
        if len(self.outputs) != problem.n_inputs:
            raise InvalidArgumentError(f"outputs has {len(self.outputs)} labels, the controller's "
                                       f"problem {problem.n_inputs} inputs")
        if u0 is None:
            raise InvalidArgumentError("u0 is required: the set-points sent before the first "
                                       "measurement")
        u = np.asarray(u0, dtype=float).reshape(-1)
        if u.size != problem.n_inputs or not np.all(np.isfinite(u)):
            raise InvalidArgumentError(f"u0 must be {problem.n_inputs} finite numbers, got {u0!r}")
        self.input_scale = _scales(input_scale, self.inputs, "input_scale")
        self.output_scale = _scales(output_scale, self.outputs, "output_scale")
        controller.reset()
        self._controller = controller
        self._u = u.copy()
        self.meta = controller_meta(self.inputs, self.outputs)
        return self.meta

    def create(self, num: int, model: str, **model_params: Any) -> list[Any]:
        """Create the one controller entity (called by mosaik)."""
        if model != MODEL:
            raise InvalidArgumentError(f"model must be {MODEL!r}, got {model!r}")
        if num != 1 or self._eid is not None or model_params:
            raise InvalidArgumentError("a ControllerSimulator runs exactly one Controller entity "
                                       "without parameters; start one simulator per controller")
        self._eid = f"{MODEL}-0"
        return [{"eid": self._eid, "type": MODEL}]

    def _measurement(self, data: Mapping[str, Mapping[str, Any]]) -> FloatArray | None:
        y = np.full(len(self.inputs), np.nan)
        for i, label in enumerate(self.inputs):
            values = data.get(label)
            if not values:
                return None
            if len(values) > 1:
                raise InvalidArgumentError(f"input {label!r} is connected to {len(values)} "
                                           f"sources ({sorted(values)}); a measurement has one")
            y[i] = float(next(iter(values.values())))
        y *= self.input_scale
        return y if np.all(np.isfinite(y)) else None

    def step(self, time: int, inputs: Mapping[str, Any], max_advance: int) -> int:
        """One controller step from the newest measurement (called by mosaik)."""
        assert self._controller is not None
        y = self._measurement(inputs.get(self._eid, {})) if self._eid else None
        held, residual = True, math.nan
        if y is not None:
            try:
                info = self._controller.step(self._u, y)
            except FeedbackOptError as exc:  # a classified failure: hold the set-point
                _log.warning("controller step at time %s failed, set-point held: %s", time, exc)
            else:
                if np.all(np.isfinite(info.u_next)):
                    self._u = np.asarray(info.u_next, dtype=float).copy()
                    held, residual = False, float(info.residual)
        h = self._history
        h["time"].append(int(time))
        h["y"].append(None if y is None else y.tolist())
        h["u"].append(self._u.tolist())
        h["residual"].append(residual)
        h["held"].append(held)
        return time + self.step_size

    def get_data(self, outputs: Mapping[str, Sequence[str]]) -> dict[str, Any]:
        """The set-points by label (called by mosaik)."""
        where = {lab: i for i, lab in enumerate(self.outputs)}
        data: dict[str, dict[str, float]] = {}
        for eid, attrs in outputs.items():
            if eid != self._eid:
                raise InvalidArgumentError(f"unknown entity {eid!r}")
            row: dict[str, float] = {}
            for attr in attrs:
                if attr not in where:
                    raise InvalidArgumentError(f"{attr!r} is not an output of the controller")
                k = where[attr]
                row[attr] = float(self.output_scale[k] * self._u[k])
            data[eid] = row
        return data

    def get_history(self) -> dict[str, list[Any]]:
        """Every step so far: ``time``, ``y`` (None where held for want of one), ``u`` after
        the step, ``residual`` and ``held`` (an extra method: callable from the scenario)."""
        return {k: list(v) for k, v in self._history.items()}

    @property
    def u(self) -> FloatArray:
        """The newest set-points."""
        return self._u.copy()


def main() -> None:
    """Serve a :class:`ControllerSimulator` to mosaik: ``python -m feedbackopt.cosim HOST:PORT``
    (started by mosaik's ``cmd`` starter), or ``... HOST:PORT --remote`` to listen there for
    mosaik's ``connect`` starter."""
    mosaik_api_v3.start_simulation(ControllerSimulator(), "feedbackopt controller")

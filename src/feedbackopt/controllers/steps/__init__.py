"""How :class:`~feedbackopt.ProjectedGradient` solves the QP of eq. (11): its strategies.

* :mod:`.dense`: the reference path (any data, any backend, screening and constraint
  generation); every other strategy is tested against it;
* :mod:`.compiled`: the hot and lean steps of a QP that keeps its form (numba, DAQP's C
  workspace), bound after a reference step over all rows;
* :mod:`.working_set`: constraint generation for a sensitivity given by rows and
  products (a :class:`~feedbackopt.sensitivity.SensitivityOperator`, feeder scale);
* :mod:`.relaxed`: the QP with penalized slacks when it is infeasible (Assumption 2 fails).

The controller (:mod:`feedbackopt.controllers.projected_gradient`) holds eq. (6)-(7) and
chooses among them; each takes the step size as an argument per step.
"""

from .compiled import CompiledStep, compiled_step_applies
from .dense import DenseStep
from .relaxed import infeasible_message, relaxed_step
from .working_set import WorkingSetQP, WorkingSetStep

__all__ = ["CompiledStep", "DenseStep", "WorkingSetQP", "WorkingSetStep", "compiled_step_applies",
           "infeasible_message", "relaxed_step"]

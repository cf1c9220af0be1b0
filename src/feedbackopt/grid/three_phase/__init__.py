"""Unbalanced three-phase grids: per-phase set-points, phase voltages, loadings and VUF.

``GridPlant(net)`` on a pandapower net with asymmetric elements (or
``GridPlant(net, phases=3)``) is a :class:`ThreePhaseGridPlant`: power-grid-model's
asymmetric power flow by default, pandapower's ``runpp_3ph`` as the second engine,
with analytic sensitivities from the three-phase power-flow Jacobian
(:class:`ThreePhaseLinearization`). :func:`three_phase_problem` gives per-phase
voltage bands, a VUF limit, per-phase loading limits and single-phase inverter
capabilities. See docs/three_phase.md.
"""

from .admittance import ThreePhaseAdmittance, pgm_three_phase_admittance
from .engine import PandapowerThreePhaseEngine, PgmThreePhaseEngine, ThreePhaseResult
from .linearization import ThreePhaseLinearization, vuf
from .plant import ThreePhaseGridPlant
from .spec import check_zero_sequence, has_asymmetric_elements

__all__ = ["PandapowerThreePhaseEngine", "PgmThreePhaseEngine", "ThreePhaseAdmittance",
           "ThreePhaseGridPlant", "ThreePhaseLinearization", "ThreePhaseResult",
           "check_zero_sequence", "has_asymmetric_elements", "pgm_three_phase_admittance", "vuf"]

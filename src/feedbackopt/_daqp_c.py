"""Former location of DAQP's C workspace: the module is :mod:`feedbackopt._qp.daqp_c`.

Importing ``feedbackopt._daqp_c`` gives that module itself (not a copy), so that its state
and settings (``_state``, ``TESTED_VERSIONS``) are the ones the QP layer reads.
"""

import sys

from ._qp import daqp_c as _daqp_c

sys.modules[__name__] = _daqp_c

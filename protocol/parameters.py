"""Moved to :mod:`dualarm_hil.paper.parameters` (the paper's numbers are not about the wire).

Kept as an alias for code written before the move; import ``dualarm_hil.paper.parameters``.
"""

from dualarm_hil.paper.parameters import *  # noqa: F403

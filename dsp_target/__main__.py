"""``python -m dualarm_hil.dsp_target [OPTIONS]``: the DSP target, as ``dualarm-hil target``.

The host starts its target this way: the target process imports only ``dsp_target``,
``protocol``, ``paper`` and ``common`` (no host code, no root CLI).
"""

from __future__ import annotations

import sys

from dualarm_hil.common.click_main import run_click_main
from dualarm_hil.dsp_target.commands import target

if __name__ == "__main__":
    run_click_main(target, sys.argv[1:], prog_name="dualarm-hil target")

"""``python -m dualarm_hil``: the ``dualarm-hil`` command."""

from __future__ import annotations

from dualarm_hil.tools.cli import main

if __name__ == "__main__":
    main()

"""``python -m psu_opt`` is ``psu-opt``."""

import sys

try:
    from psu_opt.cli import entry
except KeyboardInterrupt:  # before psu_opt.cli could take it (it handles Ctrl-C from its first import on)
    print("psu-opt: interrupted", file=sys.stderr)
    sys.exit(130)

sys.exit(entry())

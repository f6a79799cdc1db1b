"""``python -m psu_opt`` is ``psu-opt``."""

import sys

try:
    from psu_opt.cli import entry
except KeyboardInterrupt:  # before psu_opt.cli could take it (it handles Ctrl-C from its first import on)
    from psu_opt._interrupt import forget_unhandled_interrupt

    print("psu-opt: interrupted", file=sys.stderr)
    forget_unhandled_interrupt()
    sys.exit(130)

sys.exit(entry())

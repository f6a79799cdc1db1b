"""``python -m psu_opt.cli`` is ``psu-opt``."""

import sys

from psu_opt.cli import main

sys.exit(main())

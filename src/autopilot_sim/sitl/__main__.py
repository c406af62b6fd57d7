"""``python -m autopilot_sim.sitl``: see :mod:`autopilot_sim.sitl.cli`."""

import sys

from autopilot_sim.sitl.cli import main

sys.exit(main())

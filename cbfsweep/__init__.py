"""cbfsweep: batch sweeps of exponential control barrier function gains for a UR10 arm.

The study reproduced here is McIlvanna et al., "Reinforcement Learning-Enhanced
Control Barrier Functions for Robot Manipulators" (IFAC 2023).
"""

from __future__ import annotations

import logging

__version__ = "0.1.0"

# A library logs, it does not print: without a handler the CLI installs (a worker process, a
# script), cbfsweep's records go nowhere instead of to Python's last-resort stderr handler.
logging.getLogger(__name__).addHandler(logging.NullHandler())

#: The logger of the few notices a user should see without ``--verbose`` (at INFO: a cold
#: compilation of the simulation kernel); the CLI shows it at INFO.
NOTICE_LOGGER = f"{__name__}.notice"

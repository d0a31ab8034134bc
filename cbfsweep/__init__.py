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

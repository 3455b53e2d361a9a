"""Task modules; importing this package registers every implemented task with ``base.register``."""

from admitdiff.sim.tasks import door, drawer  # noqa: F401  (registration side effect)
from admitdiff.sim.tasks import draw, insertion, wipe  # noqa: F401  (grasping tasks; see tools.py)

"""Scripted compliant demonstrators, one per task, executed through the shared admittance Executor.

``run_episode(task, seed)`` runs one randomized demonstration and returns an :class:`EpisodeRecord` (per-step
numpy arrays keyed by ``admitdiff.keys`` names plus the demo keys of ``demos.base``, and EpisodeMeta-shaped
metadata). ``DEMONSTRATORS`` maps task names to demonstrator classes.
"""

from admitdiff.demos.base import (DEMO_GAINS, DEMO_PHASE, DEMO_POINT, LIMIT_NAMES, PHASES, TRACE_KEYS,
                                  TRACE_LIMITS, DemoNoise, Demonstrator, EpisodeRecord, make_sim, demo_env, observation,
                                  run_episode)
from admitdiff.demos.door import DoorDemonstrator
from admitdiff.demos.drawer import DrawerDemonstrator
from admitdiff.demos.draw import DrawDemonstrator
from admitdiff.demos.insertion import InsertionDemonstrator
from admitdiff.demos.robosuite_wipe import RobosuiteWipeDemonstrator
from admitdiff.demos.wipe import WipeDemonstrator

DEMONSTRATORS: dict[str, type[Demonstrator]] = {
    cls.task_name: cls for cls in (DoorDemonstrator, DrawerDemonstrator, InsertionDemonstrator, WipeDemonstrator,
                                   DrawDemonstrator, RobosuiteWipeDemonstrator)
}

__all__ = [
    "DEMONSTRATORS", "Demonstrator", "DemoNoise", "EpisodeRecord", "run_episode", "make_sim", "demo_env", "observation",
    "DoorDemonstrator", "DrawerDemonstrator", "InsertionDemonstrator", "WipeDemonstrator", "DrawDemonstrator",
    "RobosuiteWipeDemonstrator",
    "PHASES",
    "DEMO_POINT", "DEMO_GAINS", "DEMO_PHASE", "TRACE_LIMITS", "TRACE_KEYS", "LIMIT_NAMES",
]

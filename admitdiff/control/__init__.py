"""Pure-torch control (no MuJoCo): chunk interpolation, admittance (paper eq. 7-9), gain tuning."""

from admitdiff.control.admittance import (
    INFO_KEYS, PAPER_GAINS, AdmittanceConfig, AdmittanceController, admittance_step, critical_damping,
    damping_ratio, rollout,
)
from admitdiff.control.interpolate import Chunk, Desired, interpolate, query_times

__all__ = [
    "INFO_KEYS", "PAPER_GAINS", "AdmittanceConfig", "AdmittanceController", "admittance_step",
    "critical_damping", "damping_ratio", "rollout", "Chunk", "Desired", "interpolate", "query_times",
]

"""Pure-torch control (no MuJoCo): chunk interpolation, admittance (paper eq. 7-9), gain tuning."""

from admitdiff.control.admittance import (
    INFO_KEYS, AdmittanceConfig, admittance_step, critical_damping, damping_ratio, rollout, step_coefficients,
)
from admitdiff.control.interpolate import Chunk, Desired, interpolate, query_times
from admitdiff.control.tuning import ContactModel, ControlTraces, TuneBounds, identify_contact, tune_gains

__all__ = [
    "INFO_KEYS", "AdmittanceConfig", "admittance_step",
    "critical_damping", "damping_ratio", "rollout", "step_coefficients",
    "Chunk", "Desired", "interpolate", "query_times",
    "ContactModel", "ControlTraces", "TuneBounds", "identify_contact", "tune_gains",
]

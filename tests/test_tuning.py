"""admitdiff.control.tuning: contact identification on synthetic springs, gain tuning lowers force RMSE."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from admitdiff.sim.tasks.base import TaskConfig
from admitdiff.control.admittance import AdmittanceConfig, rollout
from admitdiff.control.tuning import (
    ContactModel, ControlTraces, TuneBounds, force_rmse, identify_contact, tune_gains,
)
from admitdiff.keys import TRACE_FORCE_DESIRED, TRACE_POS_DESIRED

F64 = torch.float64
DT = 0.002


def _table(k_e: float = 2.0e4, z_s: float = 0.1) -> ContactModel:
    return ContactModel(stiffness=(0.0, 0.0, k_e), surface=(0.0, 0.0, z_s))


def test_contact_model_force_sign():
    table = _table()
    p = torch.tensor([[0.4, 0.0, 0.099], [0.4, 0.0, 0.101]], dtype=F64)
    f = table.force(p, torch.zeros_like(p))
    # 1 mm into the table: pushed UP by k_e * 1 mm (force BY the table ON the hand); above it: nothing
    torch.testing.assert_close(f, torch.tensor([[0.0, 0.0, 20.0], [0.0, 0.0, 0.0]], dtype=F64))
    wall = ContactModel(stiffness=(8e3, 0.0, 0.0), surface=(0.5, 0.0, 0.0), normal_sign=(-1.0, 1.0, 1.0))
    f = wall.force(torch.tensor([[0.502, 0.0, 0.0]], dtype=F64), torch.zeros(1, 3, dtype=F64))
    torch.testing.assert_close(f, torch.tensor([[-16.0, 0.0, 0.0]], dtype=F64))


def test_identify_recovers_springs_from_closed_loop_traces():
    """Traces from the controller pressing on a table (z, normal +z) and a wall (x, normal -x), noisy F/T."""
    truth = ContactModel(stiffness=(8.0e3, 0.0, 2.0e4), surface=(0.5, 0.0, 0.1), normal_sign=(-1.0, 1.0, 1.0))
    T, B = 600, 3
    t = torch.arange(T, dtype=F64) * DT
    p_d = torch.zeros(B, T, 3, dtype=F64)
    p_d[..., 0] = 0.5 + torch.tensor([[0.002], [0.004], [0.001]], dtype=F64) * (1 + torch.sin(3 * t))
    p_d[..., 1] = 0.01 * torch.sin(2 * t)
    p_d[..., 2] = 0.1 - torch.tensor([[0.001], [0.003], [0.002]], dtype=F64) * (1 + torch.cos(4 * t))
    force_d = torch.zeros(B, T, 3, dtype=F64)
    force_d[..., 2] = 8.0
    cfg = AdmittanceConfig.from_dict(TaskConfig.load("wipe").admittance)
    p, _, F, _ = rollout(cfg, p_d[:, 0] + torch.tensor([0.0, 0.0, 0.005], dtype=F64), p_d, force_d, truth)
    gen = torch.Generator().manual_seed(0)
    F_noisy = F + 0.3 * torch.randn(F.shape, generator=gen, dtype=F64)
    model = identify_contact(p, F_noisy)
    assert model.stiffness[0] == pytest.approx(8.0e3, rel=0.03)
    assert model.stiffness[2] == pytest.approx(2.0e4, rel=0.03)
    assert model.stiffness[1] == 0.0 and model.n_contact[1] == 0
    assert model.normal_sign[0] == -1.0 and model.normal_sign[2] == 1.0
    assert model.surface[0] == pytest.approx(0.5, abs=2e-4) and model.surface[2] == pytest.approx(0.1, abs=2e-4)
    assert model.r2[2] > 0.95


def test_identify_recovers_contact_damping():
    T = 2000
    t = np.arange(T) * DT
    z = 0.1 - 0.003 * (1 + np.sin(2 * np.pi * 1.3 * t)) + 0.001  # in and out of contact
    d = 0.1 - z
    d_dot = -np.gradient(z, DT)
    f = np.where(d > 0, np.maximum(1.5e4 * d + 60.0 * d_dot, 0.0), 0.0)
    pos = np.stack([np.full(T, 0.4), np.zeros(T), z], 1)
    force = np.stack([np.zeros(T), np.zeros(T), f + np.random.default_rng(1).normal(0, 0.1, T)], 1)
    model = identify_contact(torch.tensor(pos), torch.tensor(force), DT)
    assert model.stiffness[2] == pytest.approx(1.5e4, rel=0.03)
    assert model.damping[2] == pytest.approx(60.0, rel=0.1)


def test_identify_bad_input():
    with pytest.raises(ValueError, match=r"must both be \(T, 3\) or \(B, T, 3\)"):
        identify_contact(np.zeros((10, 3)), np.zeros((10, 2)))
    bad = np.zeros((10, 3))
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        identify_contact(bad, np.zeros((10, 3)))
    pos = np.stack([np.zeros(50), np.zeros(50), np.linspace(0.1, 0.09, 50)], 1)
    force = np.zeros((50, 3))
    force[:, 2] = np.linspace(20, 2, 50)  # force FALLS as the hand goes deeper: not a spring
    with pytest.raises(ValueError, match="does not grow with penetration"):
        identify_contact(pos, force)


def _pressing_traces(B: int = 2, T: int = 300) -> ControlTraces:
    t = torch.arange(T, dtype=F64) * DT
    p_d = torch.zeros(B, T, 3, dtype=F64)
    p_d[..., 0] = 0.4
    p_d[..., 2] = 0.1 - torch.linspace(0.001, 0.002, B, dtype=F64)[:, None]
    force_d = torch.zeros(B, T, 3, dtype=F64)
    force_d[..., 2] = 10.0 + 5.0 * torch.sin(2 * math.pi * 2.0 * t)
    return ControlTraces(p_d, force_d)


def _zeta_contact(cfg: AdmittanceConfig, model: ContactModel) -> np.ndarray:
    m, b, k, ke = (np.asarray(x) for x in (cfg.mass, cfg.damping, cfg.stiffness, model.stiffness))
    return b / (2 * np.sqrt(m * (k + ke)))


def test_tuning_lowers_rmse_and_keeps_damping_ratio():
    model = _table()
    traces = _pressing_traces()
    init = AdmittanceConfig.from_dict(TaskConfig.load("door").admittance)
    tuned, rep = tune_gains(model, traces, init, steps=20, lr=0.1)
    assert rep["rmse_after"] < 0.7 * rep["rmse_before"]
    assert rep["loss_history"][0] == pytest.approx(rep["rmse_before"])
    assert np.all(_zeta_contact(tuned, model) >= 0.7 - 1e-9)
    assert min(rep["zeta_contact"]) >= 0.7 - 1e-9
    # the report is honest: re-simulating the returned config gives rmse_after
    _, _, F, _ = rollout(tuned, traces.p_d[:, 0], traces.p_d, traces.force_d, model)
    assert float(force_rmse(F, traces.force_d)) == pytest.approx(rep["rmse_after"], rel=1e-9)
    # the free axes (no contact, F_d = 0) keep their gains
    assert tuned.stiffness[0] == pytest.approx(init.stiffness[0], rel=1e-6)
    assert tuned.dt == init.dt and tuned.force_limit_n == init.force_limit_n


def test_tuning_from_infeasible_init_projects_onto_bounds():
    model = _table(k_e=5.0e3)
    init = AdmittanceConfig(mass=5.0, damping=60.0, stiffness=2000.0)  # zeta_contact = 60 / (2 sqrt(5 * 7000)) = 0.16
    assert float(_zeta_contact(init, model)[2]) < 0.7
    tuned, rep = tune_gains(model, _pressing_traces(B=1, T=200), init, steps=5, lr=0.05,
                            bounds=TuneBounds(zeta_min=0.8))
    assert rep["init_projected"] is True
    assert np.all(_zeta_contact(tuned, model) >= 0.8 - 1e-9)
    assert np.all(np.asarray(rep["omega_n"]) <= 100.0)


def test_traces_and_bounds_validation():
    traces = _pressing_traces(B=1, T=10)
    got = ControlTraces.from_mapping({TRACE_POS_DESIRED: traces.p_d, TRACE_FORCE_DESIRED: traces.force_d})
    assert torch.equal(got.p_d, traces.p_d)
    with pytest.raises(ValueError, match="missing keys"):
        ControlTraces.from_mapping({TRACE_POS_DESIRED: traces.p_d})
    with pytest.raises(ValueError, match="ControlTraces.force_d must have the shape of p_d"):
        ControlTraces(traces.p_d, traces.force_d[:, :5])
    with pytest.raises(ValueError, match="zeta_min < zeta_max"):
        TuneBounds(zeta_min=0.7, zeta_max=0.5)
    with pytest.raises(ValueError, match="ContactModel.stiffness/damping must be >= 0"):
        ContactModel(stiffness=(-1.0, 0.0, 0.0), surface=(0.0, 0.0, 0.0))

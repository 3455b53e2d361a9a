"""admitdiff.control.admittance against closed forms and scipy.signal.lsim (paper eq. 7-9)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy import signal

from admitdiff.control.admittance import (
    INFO_KEYS, AdmittanceConfig, admittance_step, critical_damping, damping_ratio, rollout, step_coefficients,
)

F64 = torch.float64
DT = 0.002
# The paper's gains (Sec. IV-B), per task: (M_d kg, B_d N s/m, K_d N/m), the same on every axis. Written here
# from the paper, independently of conf/task/*.yaml (tests/test_tasks_door_drawer.py checks those).
PAPER_GAINS = {
    "insertion": (3.0, 270.0, 1540.0),
    "door": (10.0, 900.0, 5000.0),
    "drawer": (6.0, 550.0, 3000.0),
    "wipe": (5.0, 300.0, 2000.0),
    "draw": (3.0, 270.0, 1540.0),
}


def _cfg(m, b, k, **kw) -> AdmittanceConfig:
    """Config with all safety limits off unless given."""
    return AdmittanceConfig(m, b, k, **{"max_deviation_m": None, "max_speed_m_s": None, "force_limit_n": None, **kw})


def _const(B: int, T: int, value) -> torch.Tensor:
    return torch.as_tensor(value, dtype=F64).expand(B, T, 3).clone()


def _zeros(B: int, T: int = 0) -> torch.Tensor:
    return torch.zeros((B, T, 3) if T else (B, 3), dtype=F64)


# ---- closed forms ----------------------------------------------------------------------------------------

@pytest.mark.parametrize("task", sorted(PAPER_GAINS))
def test_steady_state_offset_paper_gains_1dof(task):
    m, b, k = PAPER_GAINS[task]
    T = 2000  # 4 s, >> the slow time constant B/K (< 0.2 s)
    F, Fd = 12.0, 4.0
    force = _zeros(1, T)
    force[..., 0] = F
    force_d = _zeros(1, T)
    force_d[..., 0] = Fd
    p_d = _const(1, T, [0.3, -0.1, 0.5])
    p, v, _, _ = rollout(_cfg(m, b, k), p_d[:, 0], p_d, force_d, force)
    np.testing.assert_allclose((p[0, -1] - p_d[0, -1]).numpy(), [(F - Fd) / k, 0, 0], atol=1e-9)
    assert float(v[0, -1].abs().max()) < 1e-8


def test_steady_state_3dof_per_axis_gains():
    m, b, k = (3.0, 6.0, 10.0), (270.0, 550.0, 900.0), (1540.0, 3000.0, 5000.0)
    T = 2500
    p_d0 = torch.tensor([[0.4, 0.0, 0.3], [0.5, 0.1, 0.2]], dtype=F64)
    force = torch.tensor([[5.0, -8.0, 20.0], [-3.0, 0.0, 7.0]], dtype=F64)
    force_d = torch.tensor([[0.0, 2.0, 10.0], [1.0, 1.0, 1.0]], dtype=F64)
    ex = lambda x: x[:, None].expand(2, T, 3)  # noqa: E731
    p, _, _, info = rollout(_cfg(m, b, k), p_d0, ex(p_d0), ex(force_d), ex(force))
    expected = (force - force_d) / torch.tensor(k, dtype=F64)
    torch.testing.assert_close(p[:, -1] - p_d0, expected, atol=1e-9, rtol=0)
    assert set(info) == set(INFO_KEYS) and not any(bool(x.any()) for x in info.values())


def test_one_step_closed_form():
    """One substep by hand (eq. 8-9, semi-implicit): v' = v + dt (a_d + (F - F_d - B (v - v_d) - K (p - p_d)) / M),
    p' = p + dt v'."""
    m, b, k = np.array([6.0, 3.0, 10.0]), np.array([550.0, 270.0, 900.0]), np.array([3000.0, 1540.0, 5000.0])
    p, v = np.array([0.01, -0.02, 0.005]), np.array([0.03, 0.0, -0.01])
    F, Fd = np.array([4.0, -2.0, 12.0]), np.array([0.0, 1.0, 10.0])
    pd, vd, ad = np.array([0.0, -0.015, 0.0]), np.array([0.02, 0.01, 0.0]), np.array([0.1, 0.0, -0.2])
    v_new = v + DT * (ad + (F - Fd - b * (v - vd) - k * (p - pd)) / m)
    p_new = p + DT * v_new
    T = lambda x: torch.tensor(x, dtype=F64).view(1, 3)  # noqa: E731
    coef = step_coefficients(torch.tensor(m), torch.tensor(b), torch.tensor(k), DT)
    pt, vt, *flags = admittance_step(T(p), T(v), T(F), T(Fd), T(pd), T(vd), T(ad), coef)
    np.testing.assert_allclose(pt[0].numpy(), p_new, rtol=0, atol=1e-15)
    np.testing.assert_allclose(vt[0].numpy(), v_new, rtol=0, atol=1e-13)
    assert flags == [None, None, None]


def _lsim_reference(m, b, k, u, t, x0=(0.0, 0.0)):
    sys = signal.StateSpace([[0, 1], [-k / m, -b / m]], [[0], [1 / m]], [[1, 0]], [[0]])
    _, y, _ = signal.lsim(sys, u, t, X0=list(x0), interp=False)  # zero-order hold, like a 500 Hz sampled F
    return y


@pytest.mark.parametrize("task", sorted(PAPER_GAINS))
def test_step_response_matches_lsim_within_1_percent(task):
    """A force step on x and a p_d step on y, 2 s; rollout output k is the state at t = (k + 1) dt."""
    m, b, k = PAPER_GAINS[task]
    T = 1000
    t = np.arange(T + 1) * DT
    force = _zeros(1, T)
    force[..., 0] = 10.0
    p_d = _zeros(1, T)
    p_d[..., 1] = 0.01
    p, _, _, _ = rollout(_cfg(m, b, k), _zeros(1), p_d, _zeros(1, T), force)
    ref_x = _lsim_reference(m, b, k, np.full(T + 1, 10.0), t)[1:]
    ref_y = _lsim_reference(m, b, k, np.full(T + 1, k * 0.01), t)[1:]
    assert np.abs(p[0, :, 0].numpy() - ref_x).max() <= 0.01 * abs(10.0 / k)
    assert np.abs(p[0, :, 1].numpy() - ref_y).max() <= 0.01 * 0.01


def test_tracking_moving_pd_with_feedforward_matches_lsim():
    """Sinusoidal p_d with exact v_d, a_d plus a force step: M p'' + B p' + K p = F + M a_d + B v_d + K p_d."""
    m, b, k = PAPER_GAINS["drawer"]
    T = 1000
    t = np.arange(T + 1) * DT
    w, amp = 2 * np.pi * 0.8, 0.02
    p_d = _zeros(1, T)
    v_d = _zeros(1, T)
    a_d = _zeros(1, T)
    p_d[0, :, 2] = torch.tensor(amp * np.sin(w * t[:-1]))
    v_d[0, :, 2] = torch.tensor(amp * w * np.cos(w * t[:-1]))
    a_d[0, :, 2] = torch.tensor(-amp * w * w * np.sin(w * t[:-1]))
    force = _zeros(1, T)
    force[..., 2] = 5.0
    v0 = v_d[:, 0].clone()
    p, _, _, _ = rollout(_cfg(m, b, k), _zeros(1), p_d, _zeros(1, T), force, v_d, a_d, v0=v0)
    u = 5.0 + k * amp * np.sin(w * t) + b * amp * w * np.cos(w * t) - m * amp * w * w * np.sin(w * t)
    ref = _lsim_reference(m, b, k, u, t, x0=(0.0, amp * w))[1:]
    err = p[0, :, 2].numpy() - ref
    assert np.sqrt(np.mean(err ** 2)) <= 0.01 * np.sqrt(np.mean(ref ** 2))
    # with exact feed-forward and no force the point tracks p_d exactly (no lag B v / K)
    p0, _, _, _ = rollout(_cfg(m, b, k), _zeros(1), p_d, _zeros(1, T), _zeros(1, T), v_d, a_d, v0=v0)
    assert float((p0[0, :-1, 2] - p_d[0, 1:, 2]).abs().max()) < 2e-4 * amp / 0.02


def test_critically_damped_step_does_not_overshoot():
    for m, k in ((3.0, 1540.0), (10.0, 5000.0), (1.0, 20000.0)):
        b = float(critical_damping(m, k))
        T = 1500
        p_d = _zeros(1, T)
        p_d[..., 0] = 0.02
        force = _zeros(1, T)
        force[..., 1] = 15.0
        p, _, _, _ = rollout(_cfg(m, b, k), _zeros(1), p_d, _zeros(1, T), force)
        x, y = p[0, :, 0], p[0, :, 1]
        assert float(x.max()) <= 0.02 + 1e-12 and bool((x[1:] >= x[:-1] - 1e-15).all())
        assert float(y.max()) <= 15.0 / k + 1e-12
        assert float(x[-1]) > 0.0199  # and it does arrive
    assert float(damping_ratio(3.0, float(critical_damping(3.0, 1540.0)), 1540.0)) == pytest.approx(1.0)


def test_underdamped_does_overshoot_control_case():
    m, k = 10.0, 5000.0
    b = 0.3 * float(critical_damping(m, k))
    T = 1000
    p_d = _zeros(1, T)
    p_d[..., 0] = 0.02
    p, _, _, _ = rollout(_cfg(m, b, k), _zeros(1), p_d, _zeros(1, T), _zeros(1, T))
    assert float(p[0, :, 0].max()) > 0.021


def test_higher_mass_rises_slower():
    _, b, k = PAPER_GAINS["drawer"]
    T = 1000
    p_d = _zeros(1, T)
    p_d[..., 0] = 0.01
    rise = {}
    for m in (3.0, 6.0, 24.0):
        p, _, _, _ = rollout(_cfg(m, b, k), _zeros(1), p_d, _zeros(1, T), _zeros(1, T))
        rise[m] = int(torch.nonzero(p[0, :, 0] >= 0.005)[0])  # steps to 50 %
    assert rise[3.0] < rise[6.0] < rise[24.0]
    # at equal damping ratio the natural frequency sqrt(K/M) sets the speed: 4x mass -> 2x rise time
    r = {}
    for m in (2.0, 8.0):
        bb = 1.0 * float(critical_damping(m, k))
        p, _, _, _ = rollout(_cfg(m, bb, k), _zeros(1), p_d, _zeros(1, T), _zeros(1, T))
        r[m] = int(torch.nonzero(p[0, :, 0] >= 0.005)[0])
    assert r[8.0] / r[2.0] == pytest.approx(2.0, rel=0.1)


def test_force_sign_against_a_table_spring():
    """F_d_z = +10 N, p_d on the surface: the point goes below p_d and F_z = F_d k_e / (k_e + K)."""
    m, b, k = PAPER_GAINS["draw"]
    k_env, z_surf = 2.0e4, 0.10
    T = 2000
    p_d = _const(1, T, [0.4, 0.0, z_surf])
    force_d = _const(1, T, [0.0, 0.0, 10.0])

    def table(p, v, i):  # force BY the table ON the hand: up (+z) when the hand is below the surface
        f = torch.zeros_like(p)
        f[:, 2] = k_env * torch.clamp(z_surf - p[:, 2], min=0.0)
        return f

    p, _, F, _ = rollout(_cfg(m, b, k), p_d[:, 0], p_d, force_d, table)
    assert float(p[0, -1, 2]) < z_surf
    assert float(F[0, -1, 2]) == pytest.approx(10.0 * k_env / (k_env + k), rel=1e-6)
    assert float(p[0, -1, 2] - z_surf) == pytest.approx(-10.0 / (k + k_env), rel=1e-6)


# ---- safety limits -----------------------------------------------------------------------------------------

def test_force_limit_stops_motion_into_contact():
    m, b, k = PAPER_GAINS["door"]
    cfg = AdmittanceConfig(m, b, k, force_limit_n=30.0, max_deviation_m=None, max_speed_m_s=None)
    T = 300
    p0 = torch.tensor([[0.5, 0.0, 0.2], [0.5, 0.0, 0.2]], dtype=F64)
    # env 0: measured 40 N up (> limit) but asks for 80 N: the law would push DOWN, into the contact
    # env 1: same request with 20 N measured (< limit): it is allowed to push down
    force = torch.tensor([[0.0, 0.0, 40.0], [0.0, 0.0, 20.0]], dtype=F64)[:, None].expand(2, T, 3)
    force_d = torch.tensor([0.0, 0.0, 80.0], dtype=F64).expand(2, T, 3)
    v_d = torch.tensor([0.05, 0.0, 0.0], dtype=F64).expand(2, T, 3)  # tangential motion is kept
    p_d = p0[:, None] + v_d * DT * torch.arange(T, dtype=F64)[None, :, None]
    p, _, _, info = rollout(cfg, p0, p_d, force_d, force, v_d)
    assert bool(info["force_limited"][0].all()) and not bool(info["force_limited"][1].any())
    z = torch.cat([p0[:1, 2], p[0, :, 2]]).numpy()
    assert np.all(np.diff(z) >= -1e-15)
    # it backs off at exactly (|F| - limit) / B = 10 N / 900 N s/m (the law alone would push down)
    assert z[-1] - z[0] == pytest.approx(T * DT * (40.0 - 30.0) / b, rel=1e-9)
    assert float(p[0, -1, 0]) > 0.5 + 0.01
    assert float(p[1, -1, 2]) < 0.2 - 0.005


def test_force_limit_random_directions_never_increase_force():
    """Random states, every force F taken as a stiff spring contact along F (k_env: the force BY the surface ON the
    hand falls by k_env per metre the hand moves along F): over the limit, no step raises |F|, where the same
    steps without the limit raise it in some states; under it, the limit changes nothing."""
    gen = torch.Generator().manual_seed(0)
    B, limit, k_env = 256, 50.0, 2.0e4
    m, b, k = PAPER_GAINS["wipe"]
    coef = step_coefficients(*(torch.full((3,), x, dtype=F64) for x in (m, b, k)), DT, force_limit=limit)
    p = torch.randn(B, 3, generator=gen, dtype=F64) * 0.01
    v = torch.randn(B, 3, generator=gen, dtype=F64) * 0.3
    force = torch.randn(B, 3, generator=gen, dtype=F64) * 60
    force_d = torch.randn(B, 3, generator=gen, dtype=F64) * 60
    p_d = torch.randn(B, 3, generator=gen, dtype=F64) * 0.01
    f_hat = force / force.norm(dim=-1, keepdim=True)
    over = force.norm(dim=-1) > limit

    def force_after(p_new):   # |F| after the step, against the spring contact along f_hat
        return (force.norm(dim=-1) - k_env * ((p_new - p) * f_hat).sum(-1)).abs()

    free, *_ = admittance_step(p, v, force, force_d, p_d, _zeros(B), _zeros(B), coef._replace(force_limit=None))
    assert int((force_after(free) > force.norm(dim=-1))[over].sum()) > 5      # unlimited: some push harder
    for skip in (False, True):
        p_new, v_new, _, _, limited = admittance_step(p, v, force, force_d, p_d, _zeros(B), _zeros(B), coef, skip)
        assert torch.equal(limited, over) and int(over.sum()) > 20
        assert bool((force_after(p_new)[over] <= force.norm(dim=-1)[over] + 1e-9).all())
        torch.testing.assert_close(p_new[~over], free[~over], atol=0, rtol=0)


def test_force_limit_holds_a_slanted_contact_at_the_limit():
    """A contact whose force is not normal to the surface (here 45 deg, as friction or a hinged handle
    makes it): p_d drives 9 cm into the surface. Removing only the motion along -F (this controller's
    earlier rule) lets the command slide in along the surface: the force reached 470 N here, the same as with
    no limit at all; the back-off settles it at the limit."""
    m, b, k = PAPER_GAINS["door"]
    limit, k_env = 30.0, 20000.0  # N, N/m
    cfg = AdmittanceConfig(m, b, k, force_limit_n=limit, max_deviation_m=None, max_speed_m_s=None)
    d = torch.tensor([2 ** -0.5, 0.0, 2 ** -0.5], dtype=F64)  # direction of F (world)

    def contact(p, v, i):  # surface z = 0 below the hand; F BY the surface ON the hand
        return k_env * (-p[:, 2:3]).clamp_min(0.0) * d

    T = 2000  # 4 s
    z_d = (0.01 - 0.05 * torch.arange(T, dtype=F64) * DT).clamp_min(-0.09)
    p_d = torch.stack([torch.zeros(T, dtype=F64), torch.zeros(T, dtype=F64), z_d], -1)[None]  # (1, T, 3)
    p, _, F, info = rollout(cfg, p_d[:, 0], p_d, _zeros(1, T), contact)
    fn = F[0].norm(dim=-1)
    assert bool(info["force_limited"][0, -500:].any())
    assert float(fn[-500:].max()) < 1.05 * limit and float(fn[-500:].mean()) > 0.95 * limit
    unlimited, *_ = rollout(cfg, p_d[:, 0], p_d, _zeros(1, T), contact, limits=False)
    assert float(contact(unlimited[0, -1:], None, 0).norm()) > 4 * limit


def test_speed_and_deviation_clamps():
    m, b, k = PAPER_GAINS["insertion"]
    cfg = AdmittanceConfig(m, b, k, max_deviation_m=0.01, max_speed_m_s=0.2, force_limit_n=None)
    # p_d jumps by 10 cm: the command follows at most at 0.2 m/s
    T = 1500
    p_d = _const(1, T, [0.1, 0.0, 0.0])
    p, _, _, info = rollout(cfg, _zeros(1), p_d, _zeros(1, T), _zeros(1, T))
    steps = torch.diff(torch.cat([_zeros(1)[:, None], p], 1), dim=1).norm(dim=-1)
    assert float(steps.max()) <= 0.2 * DT * (1 + 1e-12)
    assert bool(info["speed_clamped"].any()) and bool(info["deviation_clamped"].any())
    assert float(p[0, -1, 0]) == pytest.approx(0.1, abs=1e-6)
    # a large constant force without contact: the compliant offset saturates at max_deviation (norm)
    f = _const(1, 500, [300.0, 300.0, 0.0])  # (F / K) = 0.27 m >> 1 cm
    p, _, _, info = rollout(cfg, _zeros(1), _zeros(1, 500), _zeros(1, 500), f)
    assert float(p[0, -1].norm()) == pytest.approx(0.01, rel=1e-9)
    assert bool(info["deviation_clamped"][0, -1])
    torch.testing.assert_close(p[0, -1, 0], p[0, -1, 1])  # norm clamp keeps the direction


# ---- differentiability ---------------------------------------------------------------------------------------

def test_gradcheck_single_step_wrt_gains_and_inputs():
    gen = torch.Generator().manual_seed(1)
    B = 3
    args = [torch.randn(B, 3, generator=gen, dtype=F64) * s for s in (0.01, 0.05, 10, 5, 0.01, 0.05, 0.5)]
    gains = [torch.tensor([3.0, 6.0, 10.0], dtype=F64), torch.tensor([270.0, 550.0, 900.0], dtype=F64),
             torch.tensor([1540.0, 3000.0, 5000.0], dtype=F64)]
    inputs = [x.requires_grad_(True) for x in args + gains]

    def f(p, v, force, force_d, p_d, v_d, a_d, m, b, k):
        coef = step_coefficients(m, b, k, DT, max_deviation=0.05, max_speed=1.0, force_limit=100.0)
        p_new, v_new, *_ = admittance_step(p, v, force, force_d, p_d, v_d, a_d, coef)
        return p_new, v_new

    assert torch.autograd.gradcheck(f, inputs)


def test_gradcheck_rollout_smooth_path_with_limits_configured():
    """20 steps along a smooth (sinusoidal) p_d and F, limits configured but inactive, CPU skip path on."""
    T = 20
    t = torch.arange(T, dtype=F64) * DT
    p_d = torch.stack((0.01 * torch.sin(8 * t), 0.005 * torch.cos(5 * t), 0.2 + 0 * t), -1)[None]
    force = torch.stack((3 * torch.sin(6 * t), 2 + 0 * t, 5 * torch.cos(4 * t)), -1)[None]
    force_d = _const(1, T, [0.0, 1.0, 4.0])
    cfg = AdmittanceConfig(*PAPER_GAINS["drawer"])
    m = torch.full((3,), 6.0, dtype=F64, requires_grad=True)
    b = torch.full((3,), 550.0, dtype=F64, requires_grad=True)
    k = torch.full((3,), 3000.0, dtype=F64, requires_grad=True)
    p0 = p_d[:, 0].clone()
    p_d = p_d.requires_grad_(True)
    force = force.requires_grad_(True)

    def f(m, b, k, p_d, force):
        p, _, _, info = rollout(cfg, p0, p_d, force_d, force, mass=m, damping=b, stiffness=k)
        assert not any(bool(x.any()) for x in info.values())
        return p

    assert torch.autograd.gradcheck(f, (m, b, k, p_d, force))


def test_gradcheck_through_active_deviation_clamp():
    """Piecewise smooth: away from the kink the clamp is differentiable as well."""
    gen = torch.Generator().manual_seed(2)
    p = (torch.randn(2, 3, generator=gen, dtype=F64) * 0.1).requires_grad_(True)
    force = (torch.randn(2, 3, generator=gen, dtype=F64) * 10).requires_grad_(True)
    z = torch.zeros(2, 3, dtype=F64)
    gains = [torch.full((3,), x, dtype=F64) for x in PAPER_GAINS["wipe"]]

    def f(p, force):
        coef = step_coefficients(*gains, DT, max_deviation=0.02)
        p_new, _, dev, *_ = admittance_step(p, z, force, z, z, z, z, coef)
        assert bool(dev.all())
        return p_new

    assert torch.autograd.gradcheck(f, (p, force))


# ---- rollout API ----------------------------------------------------------------------------------------------

def test_stepping_matches_rollout_and_skip_path_is_exact():
    gen = torch.Generator().manual_seed(3)
    B, T = 4, 200
    cfg = AdmittanceConfig(*PAPER_GAINS["door"], max_deviation_m=0.004, max_speed_m_s=0.3, force_limit_n=40.0)
    force = torch.randn(B, T, 3, generator=gen, dtype=F64) * 25
    force_d = torch.randn(B, T, 3, generator=gen, dtype=F64) * 10
    p_d = torch.randn(B, T, 3, generator=gen, dtype=F64).cumsum(1) * 1e-3
    p_r, v_r, _, info_r = rollout(cfg, p_d[:, 0], p_d, force_d, force)
    assert all(bool(x.any()) for x in info_r.values())  # every limit acts somewhere in this run
    g = lambda x: torch.tensor(x, dtype=F64)  # noqa: E731
    coef = step_coefficients(g(cfg.mass), g(cfg.damping), g(cfg.stiffness), cfg.dt, cfg.max_deviation_m,
                             cfg.max_speed_m_s, cfg.force_limit_n)
    state = {skip: (p_d[:, 0], _zeros(B)) for skip in (False, True)}
    no = torch.zeros(B, dtype=torch.bool)
    for i in range(T):
        for skip in (False, True):
            p, v, *fl = admittance_step(*state[skip], force[:, i], force_d[:, i], p_d[:, i], _zeros(B), None,
                                        coef, skip_inactive=skip)
            state[skip] = (p, v)
            assert torch.equal(p, p_r[:, i]) and torch.equal(v, v_r[:, i])
            for key, flag in zip(INFO_KEYS, fl):
                assert torch.equal(no if flag is None else flag, info_r[key][:, i])


def test_per_env_gains():
    m, b, _ = PAPER_GAINS["drawer"]
    k = torch.tensor([[2000.0] * 3, [3000.0] * 3, [5000.0] * 3], dtype=F64)
    T = 4000
    f = _const(3, T, [10.0, 0, 0])
    p, _, _, _ = rollout(_cfg(m, b, 3000.0), _zeros(3), _zeros(3, T), _zeros(3, T), f, stiffness=k)
    torch.testing.assert_close(p[:, -1, 0], 10.0 / k[:, 0], atol=1e-9, rtol=0)


def test_config_validation_names_the_field():
    with pytest.raises(ValueError, match=r"AdmittanceConfig.mass must be > 0 kg on every axis, got \[6.0, 0.0, 6.0\]"):
        AdmittanceConfig(mass=[6.0, 0.0, 6.0], damping=550, stiffness=3000)
    with pytest.raises(ValueError, match="AdmittanceConfig.damping must be >= 0"):
        AdmittanceConfig(mass=6, damping=-1, stiffness=3000)
    with pytest.raises(ValueError, match="AdmittanceConfig.stiffness must be >= 0"):
        AdmittanceConfig(mass=6, damping=550, stiffness=[1, 2, -3])
    with pytest.raises(ValueError, match="AdmittanceConfig.stiffness must be a number or 3 numbers"):
        AdmittanceConfig(mass=6, damping=550, stiffness=[1, 2])
    with pytest.raises(ValueError, match="AdmittanceConfig.dt must be > 0"):
        AdmittanceConfig(6, 550, 3000, dt=0.0)
    with pytest.raises(ValueError, match="AdmittanceConfig.force_limit_n must be > 0 or None"):
        AdmittanceConfig(6, 550, 3000, force_limit_n=-5)
    with pytest.raises(ValueError, match="AdmittanceConfig.mass must be finite"):
        AdmittanceConfig(float("nan"), 550, 3000)
    with pytest.raises(ValueError, match=r"unknown keys \['stifness'\]"):
        AdmittanceConfig.from_dict({"mass": 6, "damping": 550, "stifness": 3000})
    with pytest.raises(ValueError, match=r"missing required keys \['stiffness'\]"):
        AdmittanceConfig.from_dict({"mass": 6, "damping": 550})
    cfg = AdmittanceConfig.from_dict({"mass": [6, 6, 3], "damping": 550, "stiffness": 3000, "force_limit_n": None})
    assert cfg.mass == (6.0, 6.0, 3.0) and cfg.force_limit_n is None
    assert AdmittanceConfig.from_dict(cfg.to_dict()) == cfg
    # An evaluation's overrides replace the task's fields; the task's mapping itself is not changed.
    task = {"mass": 6, "damping": 550, "stiffness": 3000}
    soft = AdmittanceConfig.from_dict(task, {"stiffness": [3000, 300, 300], "force_limit_n": 40})
    assert soft.stiffness == (3000.0, 300.0, 300.0) and soft.force_limit_n == 40.0 and soft.mass == (6.0, 6.0, 6.0)
    assert task == {"mass": 6, "damping": 550, "stiffness": 3000}
    with pytest.raises(ValueError, match=r"unknown keys \['stifness'\]"):
        AdmittanceConfig.from_dict(task, {"stifness": 300})


def test_interpolated_velocity_feedforward_removes_lag():
    """The documented choice of control.interpolate: v_d = segment slope, a_d = 0. A chunk moving at 0.1 m/s
    along x: with v_d the commanded point sits on p_d mid-segment; with v_d = 0 (eq. 8 literally) it lags by
    B v / K. The corner between segments is rounded, not reproduced, and stays bounded."""
    from admitdiff.control.interpolate import Chunk, interpolate, query_times
    from admitdiff.keys import ACTION_DIM, ACTION_POS, ACTION_ROT6D, SUBSTEPS

    m, b, k = PAPER_GAINS["drawer"]
    N, speed = 16, 0.1
    action = torch.zeros(1, N, ACTION_DIM, dtype=F64)
    action[..., ACTION_ROT6D] = torch.tensor([1.0, 0, 0, 0, 1, 0], dtype=F64)
    x = torch.arange(N, dtype=F64) * 0.1 * speed
    x[8:] = x[8] - (x[8:] - x[8])  # turn around at point 8: a corner with dv = -0.2 m/s
    action[0, :, ACTION_POS.start] = x
    chunk = Chunk.from_action(action, 0.0, 0.1)
    des = interpolate(chunk, query_times(0.0, (N - 1) * SUBSTEPS, DT, batch_size=1))
    cfg = _cfg(m, b, k)
    T = des.pos.shape[1]
    p_ff, _, _, _ = rollout(cfg, des.pos[:, 0], des.pos, _zeros(1, T), _zeros(1, T), des.vel, None,
                            v0=des.vel[:, 0])
    p_lag, _, _, _ = rollout(cfg, des.pos[:, 0], des.pos, _zeros(1, T), _zeros(1, T))
    mid = 7 * SUBSTEPS + 25  # middle of segment 7, after 0.7 s of constant velocity
    # rollout output k is the point at t_(k+1): compare with p_d one substep later
    err_ff = float((p_ff[0, mid - 1, 0] - des.pos[0, mid, 0]).abs())
    err_lag = float((des.pos[0, mid, 0] - p_lag[0, mid - 1, 0]))
    assert err_ff < 1e-5
    assert err_lag == pytest.approx(b * speed / k, rel=0.05)
    corner = float((p_ff[0, :-1, 0] - des.pos[0, 1:, 0]).abs().max())
    assert 1e-4 < corner < 2.5e-3  # rounded by ~dv / (closed-loop rate), millimetres
    v_cmd = torch.diff(p_ff[0, :, 0]) / DT
    assert float(torch.diff(v_cmd).abs().max()) < 0.05  # p_d jumps by dv = 0.2 m/s at the knot; p does not


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_rollout_on_cuda_matches_cpu():
    gen = torch.Generator().manual_seed(5)
    B, T = 8, 100
    cfg = AdmittanceConfig(*PAPER_GAINS["door"], max_deviation_m=0.004, force_limit_n=40.0)
    force = torch.randn(B, T, 3, generator=gen, dtype=F64) * 25
    p_d = torch.randn(B, T, 3, generator=gen, dtype=F64).cumsum(1) * 1e-3
    out = {}
    for dev in ("cpu", "cuda"):
        p, *_ = rollout(cfg, p_d[:, 0].to(dev), p_d.to(dev), torch.zeros_like(p_d).to(dev), force.to(dev))
        out[dev] = p.cpu()
    torch.testing.assert_close(out["cuda"], out["cpu"], atol=1e-12, rtol=0)


def test_rollout_rejects_bad_input():
    cfg = AdmittanceConfig(*PAPER_GAINS["wipe"])
    p_d = _zeros(2, 10)
    bad = _zeros(2, 10)
    bad[1, 4, 0] = float("inf")
    with pytest.raises(ValueError, match="rollout input force contains NaN/inf"):
        rollout(cfg, _zeros(2), p_d, _zeros(2, 10), bad)
    with pytest.raises(ValueError, match=r"force_d must have shape \(2, 10, 3\)"):
        rollout(cfg, _zeros(2), p_d, _zeros(2, 9), _zeros(2, 10))

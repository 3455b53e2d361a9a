"""The robot contract (sim.contract) is what both robots implement, and the compiled execution loop gives the
traces of a straightforward reference implementation of the same step (torch law + torch interpolation +
the Cartesian layer written out step by step in Python)."""

import mujoco
import numpy as np
import pytest
import torch

from admitdiff import keys
from admitdiff.control.admittance import admittance_step, step_coefficients
from admitdiff.control.interpolate import Chunk, interpolate
from admitdiff.sim import kernels
from admitdiff.sim.contract import ExecutionRobot, ExecutionSim
from admitdiff.sim.executor import Executor
from admitdiff.sim.tasks.base import TaskSim

pytestmark = pytest.mark.mujoco


@pytest.fixture(scope="module")
def drawer(robot_models):
    sim = TaskSim("drawer", render=False)
    yield sim
    sim.close()


def test_mujoco_robot_and_sim_implement_the_contract(drawer):
    assert isinstance(drawer.robot, ExecutionRobot) and isinstance(drawer, ExecutionSim)

    class NoCommand:  # structural: a robot without the command call is not one
        def __getattr__(self, name):
            if name == "command":
                raise AttributeError(name)
            return getattr(drawer.robot, name)

    assert not isinstance(NoCommand(), ExecutionRobot)


def test_robosuite_robot_implements_the_contract():
    pytest.importorskip("robosuite")
    from admitdiff.envs.robosuite_env import RobosuiteConfig, RobosuiteSim

    sim = RobosuiteSim(RobosuiteConfig.load("Door"), seed=0)
    try:
        assert isinstance(sim.robot, ExecutionRobot) and isinstance(sim, ExecutionSim)
        lo, hi = sim.robot.workspace
        assert sim.robot.command(hi + 1.0, [1.0, 0, 0, 0], np.full(16, 2.0))  # clamped
        np.testing.assert_array_equal(sim.robot.target_pos, hi)
        np.testing.assert_array_equal(sim.robot.finger_target, 1.0)
    finally:
        sim.close()


def test_command_clamps_and_refuses(drawer):
    r = drawer.robot
    drawer.reset(seed=0)
    lo, hi = r.workspace
    assert not r.command(r.ee_pos().copy(), [2.0, 0, 0, 0], np.zeros(16))
    np.testing.assert_array_equal(r.target_quat, [1.0, 0, 0, 0])  # normalized
    assert r.command(np.array([hi[0] + 0.2, 0.0, lo[2] - 0.1]), [1.0, 0, 0, 0], np.full(16, 9.0))
    np.testing.assert_array_equal(r.target_pos, [hi[0], 0.0, lo[2]])
    np.testing.assert_array_equal(r.finger_target, r.finger_range[:, 1])
    with pytest.raises(ValueError, match="NaN"):
        r.command([np.nan, 0, 0], [1.0, 0, 0, 0], np.zeros(16))


def _reference_execute(sim, cfg, last, point, pv):
    """One policy step written out: torch interpolation and admittance law, the workspace clamp, the speed
    limits and IK step as separate kernels with MuJoCo's own quat -> matrix, mj_step, the F/T low-pass."""
    r, m, d = sim.robot, sim.model, sim.data
    n, dt = keys.SUBSTEPS, m.opt.timestep
    t = torch.arange(1, n + 1, dtype=torch.float64) * dt
    des = interpolate(Chunk.from_action(torch.tensor(np.stack([last, point]))[None], 0.0, n * dt), t)
    g = lambda x: torch.tensor(x, dtype=torch.float64)  # noqa: E731
    coef = step_coefficients(g(cfg.mass), g(cfg.damping), g(cfg.stiffness), cfg.dt, cfg.max_deviation_m,
                             cfg.max_speed_m_s, cfg.force_limit_n)
    p, v = pv
    out = {"force": [], "cmd": [], "pos": []}
    R9 = np.zeros(9)
    alpha = dt / (1.0 / (2 * np.pi * r.cfg.ft_cutoff_hz) + dt)
    lo, hi = r.workspace
    for k in range(n):
        f = r.ft.filt.copy()
        out["force"].append(f[:3])
        p, v, *_ = admittance_step(p, v, torch.tensor(f[:3])[None], des.force[:, k], des.pos[:, k], des.vel[:, k],
                                   None, coef)
        cmd = np.clip(p[0].numpy(), lo, hi)
        out["cmd"].append(cmd)
        quat = des.quat[0, k].numpy()
        mujoco.mju_quat2Mat(R9, quat / np.linalg.norm(quat))
        fingers = np.clip(des.fingers[0, k].numpy(), r.finger_range[:, 0], r.finger_range[:, 1])
        kernels.limit_pose(r.cmd_pos, r.cmd_R, cmd, R9.reshape(3, 3), r.cfg.max_speed * dt, r.cfg.max_ang_speed * dt)
        c = r.chain
        lever = d.subtree_com[r.ft_body] - d.site_xpos[r.site]
        tau = np.zeros(6)
        q = kernels.ik_step(r.q_cmd.copy(), r.cmd_pos, r.cmd_R, c.body_pos, c.body_R, c.joint, c.axis, c.site_pos,
                            c.site_R, r.cfg.ik_rot_weight, r.cfg.ik_damping, r.arm_range[:, 0], r.arm_range[:, 1],
                            r.ft.weight, lever, tau)
        r.q_cmd[:] = q
        d.qfrc_applied[r.arm_dadr] = tau
        d.ctrl[r.arm_act] = q
        d.ctrl[r.finger_act] = fingers
        mujoco.mj_step(m, d)
        raw = r.wrench_raw()  # F/T in the keys.py convention, unfiltered (checked in test_sim_robot)
        r.ft.filt[:] += alpha * (raw - r.ft.filt)
        sim.task.physics_hook(sim)
        out["pos"].append(r.ee_pos().copy())
    return {k: np.array(x) for k, x in out.items()}, (p, v)


def test_compiled_loop_matches_reference_on_the_drawer(drawer):
    cfg = drawer.task.cfg.admittance_config()
    rng = np.random.default_rng(3)
    traces = {}
    for impl in ("compiled", "reference"):
        drawer.reset(seed=11)
        ex = Executor(drawer, cfg, "admittance")
        last = ex.current_point()
        pv = (torch.tensor(drawer.robot.ee_pos().copy())[None], torch.zeros(1, 3, dtype=torch.float64))
        rng = np.random.default_rng(3)
        out = []
        for i in range(4):
            point = last.copy()
            point[keys.ACTION_POS] += [0.02, 0.0, -0.03 * i] + rng.normal(0, 0.005, 3)
            point[keys.ACTION_ROT6D] += rng.normal(0, 0.05, 6)
            point[keys.ACTION_FINGERS] += rng.normal(0, 0.2, 16)
            point[keys.ACTION_FORCE] = [0.0, 0.0, 8.0]
            if impl == "compiled":
                tr = ex.execute(point)
                out.append((tr.force, tr.pos_cmd, tr.pos))
            else:
                ref, pv = _reference_execute(drawer, cfg, last, point, pv)
                out.append((ref["force"], ref["cmd"], ref["pos"]))
            last = point
        traces[impl] = [np.concatenate(x) for x in zip(*out)]
    for name, a, b in zip(("force N", "pos_cmd m", "pos m"), traces["compiled"], traces["reference"]):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-9 if name.endswith(" m") else 1e-6, err_msg=name)
    assert np.abs(traces["compiled"][1] - traces["compiled"][1][0]).max() > 0.02  # it did move


@pytest.mark.parametrize("task", list(keys.TASKS))
def test_compiled_segment_equals_the_stepwise_contract_loop(task, robot_models):
    """Our sims' one compiled call per policy step (C mj_step, the task's gate, its Python part only when the
    gate asks) gives the stepwise loop of the contract's calls bit for bit, in both modes, on every task."""
    from admitdiff.sim.contract import run_segment_stepwise

    sim = TaskSim(task, render=False)
    cfg = sim.task.cfg.admittance_config()
    runs = []
    try:
        for stepwise in (False, True):
            sim.reset(seed=5)
            if stepwise:
                sim.run_segment = lambda seg, p, v: run_segment_stepwise(sim, seg, p, v)
            ex = Executor(sim, cfg)
            rng = np.random.default_rng(3)
            last, rows = ex.current_point(), []
            for i in range(8):  # down into contact, a stretch in position mode, then back
                point = last.copy()
                point[keys.ACTION_POS] += [0.004, 0.0, -0.012] + rng.normal(0, 0.003, 3)
                point[keys.ACTION_ROT6D] += rng.normal(0, 0.02, 6)
                point[keys.ACTION_FINGERS] += rng.normal(0, 0.1, 16)
                point[keys.ACTION_FORCE] = [0.0, 0.0, 8.0]
                ex.mode = "position" if i in (4, 5) else "admittance"
                tr = ex.execute(point)
                rows.append((tr.force, tr.pos_cmd, tr.pos, [tr.limits[k] for k in keys.LIMIT_NAMES]))
                last = point
            runs.append((rows, sim.data.qpos.copy(), sim.data.eq_active.copy(), sim.object_state()))
    finally:
        sim.close()
    (rows_c, *state_c), (rows_s, *state_s) = runs
    for a, b in zip(rows_c, rows_s):
        for x, y in zip(a, b):
            np.testing.assert_array_equal(x, y)
    for x, y in zip(state_c, state_s):
        np.testing.assert_array_equal(x, y)
    assert np.abs(np.concatenate([r[0] for r in rows_c])).max() > 0.5  # it touched something

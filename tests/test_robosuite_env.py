"""robosuite 1.5 Door / Wipe (UR5e) through admitdiff's Executor: specs, chunk execution in both modes, the
wrench convention checked against MuJoCo's own contact forces, the admittance law's steady state, robosuite's
own success checks, the gripper mapping, seeding and bad input."""

import dataclasses

import mujoco
import numpy as np
import pytest
import torch
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import check_env_specs

pytest.importorskip("robosuite")

from admitdiff import geometry as geo  # noqa: E402
from admitdiff import keys  # noqa: E402
from admitdiff.envs.robosuite_env import (  # noqa: E402
    FLEXION_IDX, GRIPPER_QPOS, RobosuiteConfig, RobosuiteEnv, make_robosuite_env,
)
from admitdiff.envs.transforms import ChunkExecution  # noqa: E402

pytestmark = pytest.mark.mujoco

TASKS = ("Door", "Wipe")
# |F| (N) at rest after the reset settle, measured over 1 s of holding: Door's Robotiq 85 linkage chatters
# against itself (max 0.11 N measured), Wipe's wiping tool is one rigid body (< 1e-9 N measured).
REST_TOL_N = {"Door": 0.25, "Wipe": 1e-6}


@pytest.fixture(scope="module")
def envs():
    out = {t: RobosuiteEnv(t, seed=0) for t in TASKS}
    yield out
    for e in out.values():
        e.close()


def _hold(env, n=1):
    return torch.as_tensor(env.executor.current_point()).expand(n, keys.ACTION_DIM).clone()


def _subtree(m, root):
    out = set()
    for b in range(m.nbody):
        j = b
        while j > 0 and j != root:
            j = m.body_parentid[j]
        if j == root:
            out.add(b)
    return out


def _contact_force_on(m, d, bodies):
    """(3,) N, world: sum of MuJoCo's contact forces exerted ON the given bodies by everything else."""
    total, f6 = np.zeros(3), np.zeros(6)
    for i in range(d.ncon):
        c = d.contact[i]
        b1, b2 = m.geom_bodyid[c.geom1] in bodies, m.geom_bodyid[c.geom2] in bodies
        if b1 == b2:
            continue
        mujoco.mj_contactForce(m, d, i, f6)
        f_on_geom2 = c.frame.reshape(3, 3).T @ f6[:3]  # contact frame rows are its axes; normal geom1 -> geom2
        total += f_on_geom2 if b2 else -f_on_geom2
    return total


@pytest.mark.parametrize("task", TASKS)
def test_specs_and_one_chunk_in_each_mode(envs, task):
    env = envs[task]
    check_env_specs(env)
    check_env_specs(TransformedEnv(env, ChunkExecution(mode="admittance", action_horizon=2)))
    # admitdiff's world on robosuite is robosuite's world: parallel to the robot base frame (identity rotation)
    rb = env.sim.robot.rs_robot
    np.testing.assert_allclose(rb.composite_controller.get_controller_base_pose("right")[1], np.eye(3), atol=1e-12)
    for mode in ("admittance", "position"):
        tenv = TransformedEnv(env, ChunkExecution(mode=mode, action_horizon=2))
        assert env.executor.mode == mode
        td = tenv.reset()
        hold = _hold(env, 2)
        t0 = env.sim.data.time
        out = tenv.step(td.set("action", hold))["next"]
        assert env.sim.data.time - t0 == pytest.approx(2 * keys.POLICY_DT, abs=1e-9)  # 2 points x 50 x 2 ms
        n = 2 * keys.SUBSTEPS
        for k in (keys.TRACE_FORCE, keys.TRACE_FORCE_DESIRED, keys.TRACE_POS, keys.TRACE_POS_CMD, keys.TRACE_POS_DESIRED):
            assert out[k].shape == (n, 3) and bool(torch.isfinite(out[k]).all()), k
        assert bool(out["trace_valid"].all()) and env._t == 2
        # holding the current pose: robosuite's OSC keeps the F/T site within 1 mm
        assert float((out[keys.TRACE_POS] - hold[0, :3]).norm(dim=-1).max()) < 1e-3
        assert not bool(out[keys.SUCCESS][-1]) and not bool(out["done"])
    env.set_execution_mode("admittance")  # the env is shared by the module's tests
    t0 = env.sim.data.time
    env.sim.step(1)  # the adapter's physics step is ONE robosuite physics step
    assert env.sim.data.time - t0 == pytest.approx(keys.PHYSICS_DT, abs=1e-12)


@pytest.mark.parametrize("task", TASKS)
def test_wrench_at_rest_is_gravity_compensated(envs, task):
    env = envs[task]
    td = env.reset()
    r = env.sim.robot
    # robosuite's raw sensor does NOT compensate: at rest it carries the gripper's weight (support force up)
    raw_world = r.data.site_xmat[r.site].reshape(3, 3) @ r.rs_robot.ee_force["right"]
    weight = r.model.body_subtreemass[r.ft_body] * 9.81
    assert raw_world[2] == pytest.approx(weight, abs=REST_TOL_N[task] + 1e-6)
    forces = []
    for _ in range(10):  # 1 s of holding
        td = env.step(td.set("action", _hold(env)[0]))["next"]
        forces.append(td[keys.TRACE_FORCE])
    f = torch.cat(forces)
    assert float(f.norm(dim=-1).max()) < REST_TOL_N[task]
    assert float(td[keys.WRENCH][:3].norm()) < REST_TOL_N[task]


def test_wipe_pressing_matches_contact_forces_admittance_law_and_wipes_markers(envs):
    """Press robosuite's wiping pad on its table with F_d = 10 N through the admittance law, then sweep."""
    env = envs["Wipe"]
    assert env.executor.mode == "admittance"
    env.set_seed(0)
    td = env.reset()
    rs, r = env.sim.env, env.sim.robot
    m, d = r.model, r.data
    markers = np.array([d.xpos[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, mk.root_body)]
                        for mk in rs.model.mujoco_arena.markers])  # (100, 3) world, on the table top (z 0.90)
    h = env.executor.current_point()
    # a level pad (robosuite's joint noise tilts it ~3 deg; tilted, only one edge touches): z down, same yaw
    x = r.ee_mat()[:, 0].copy()
    x[2] = 0.0
    x /= np.linalg.norm(x)
    z = np.array([0.0, 0.0, -1.0])
    h[keys.ACTION_ROT6D] = geo.matrix_to_rotation6d(torch.as_tensor(np.stack([x, np.cross(z, x), z], 1))).numpy()
    z_pad = 0.9158  # m, F/T-site height with the pad resting on the table top, measured

    def go(xy, z_site, fz, n):
        nonlocal td
        start = env.executor.last_point.copy()
        goal = np.array([xy[0], xy[1], z_site])
        for i in range(1, n + 1):
            a = h.copy()
            a[keys.ACTION_POS] = start[:3] + (goal - start[:3]) * i / n
            a[keys.ACTION_FORCE] = [0.0, 0.0, fz]
            td = env.step(td.set("action", torch.as_tensor(a)))["next"]
            assert not bool(td["done"]), env.sim.failure()

    go(markers[0, :2], z_pad + 0.04, 0.0, 12)
    go(markers[0, :2], z_pad, 10.0, 10)
    go(markers[0, :2], z_pad, 10.0, 10)  # settle
    # FORCE SIGN: the table pushes the pad UP (F_z > 0), and the converted sensor reading IS the force
    # MuJoCo's contact solver applies on the gripper (measured: 1e-6 N apart; the filter lags by < 0.01 N)
    contact = _contact_force_on(m, d, _subtree(m, r.ft_body))
    assert contact[2] > 5.0
    np.testing.assert_allclose(r.wrench_raw()[:3], contact, atol=1e-4)
    np.testing.assert_allclose(r.wrench()[:3], contact, atol=0.05)
    # eq. 7 near steady state (p_d held, v_d = 0): F - F_d = K (p - p_d) + B p_dot (+ M p_ddot, negligible),
    # z axis, at the last substep of the traces; measured 0.001 N apart (without B p_dot: 0.02 N)
    K, B = env.executor.config.stiffness[2], env.executor.config.damping[2]
    e = float(td[keys.TRACE_POS_CMD][-1, 2] - td[keys.TRACE_POS_DESIRED][-1, 2])
    f_err = float(td[keys.TRACE_FORCE][-1, 2] - td[keys.TRACE_FORCE_DESIRED][-1, 2])
    v = float(env.executor.velocity_m_s[2])
    assert f_err == pytest.approx(K * e + B * v, abs=0.02)
    assert bool(rs._has_gripper_contact)  # robosuite's own contact test agrees
    # robosuite's own marker bookkeeping (its _post_action, 20 Hz) wiped the markers under the pad
    wiped = len(rs.wiped_markers)
    assert wiped > 0
    for j in (4, 8, 12):  # sweep along the marker path
        go(markers[j, :2], z_pad, 10.0, 3)
    assert len(rs.wiped_markers) >= wiped
    assert float(td[keys.OBJECT_STATE][0]) == pytest.approx(len(rs.wiped_markers) / rs.num_markers)


def test_door_success_is_robosuites_hinge_check(envs):
    env = envs["Door"]
    td = env.reset()
    rs, d = env.sim.env, env.sim.robot.data
    hold = _hold(env)[0]
    for angle, expect in ((0.25, False), (0.35, True)):  # robosuite: success when the hinge exceeds 0.3 rad
        d.qpos[rs.hinge_qpos_addr] = angle
        d.qvel[:] = 0.0
        rs.sim.forward()
        td = env.step(td.set("action", hold))["next"]
        assert bool(rs._check_success()) is expect
        assert bool(td[keys.SUCCESS]) is expect and bool(td["terminated"]) is expect
        assert float(td["reward"]) == (1.0 if expect else 0.0)
        assert float(td[keys.OBJECT_STATE][6]) == pytest.approx(angle, abs=1e-3)  # hinge_qpos observable


def test_wipe_success_is_robosuites_marker_check(envs):
    env = envs["Wipe"]
    td = env.reset()
    rs = env.sim.env
    hold = _hold(env)[0]
    td = env.step(td.set("action", hold))["next"]
    assert not bool(td[keys.SUCCESS])
    rs.wiped_markers = list(rs.model.mujoco_arena.markers)  # robosuite's own state: every marker wiped
    td = env.step(td.set("action", hold))["next"]
    assert bool(td[keys.SUCCESS]) and bool(td["terminated"]) and float(td["reward"]) == 1.0
    assert float(td[keys.OBJECT_STATE][0]) == 1.0  # proportion_wiped observable


def test_gripper_follows_mean_flexion_closure(envs):
    env = envs["Door"]
    td = env.reset()
    r = env.sim.robot
    acts = r.rs_robot._ref_joint_gripper_actuator_indexes["right"]
    q_open = td[GRIPPER_QPOS][0].item()
    assert np.all(r.fingers() == 0.0) and r.measured_closure() == 0.0  # robosuite starts the Robotiq 85 open
    a = _hold(env)[0]
    a[keys.ACTION_FINGERS] = 0.0
    a[keys.ACTION_FINGERS.start + FLEXION_IDX] = 0.3  # mean flexion closure 30 %
    for _ in range(4):
        td = env.step(td.set("action", a))["next"]
    # the rule: the Robotiq's position actuators get ctrl_lo + s (ctrl_hi - ctrl_lo) = 0.3 * 0.8 rad
    np.testing.assert_allclose(r.data.ctrl[acts], 0.3 * 0.8, atol=1e-12)
    f = td[keys.FINGERS]
    assert torch.allclose(f[FLEXION_IDX], torch.tensor(0.3, dtype=f.dtype))
    non_flex = np.setdiff1d(np.arange(keys.FINGER_DIM), FLEXION_IDX)
    assert bool((f[non_flex] == 0).all())
    assert td[GRIPPER_QPOS][0].item() > q_open + 0.05  # the driven finger joint closed (weak servo: < 0.24 rad)
    # a hold chunk from this state keeps the command (the reading is the command, not the sagging joint)
    td = env.step(td.set("action", _hold(env)[0]))["next"]
    np.testing.assert_allclose(r.data.ctrl[acts], 0.3 * 0.8, atol=1e-12)
    a[keys.ACTION_FINGERS] = 0.0  # open again (robosuite's Robotiq breaks if kept closing on nothing > 2 s)
    env.step(td.set("action", a))


def test_seeding_is_reproducible(envs):
    env = envs["Door"]

    def first(seed):
        env.set_seed(seed)
        return env.reset()[keys.OBJECT_STATE]

    a, b, c = first(3), first(3), first(4)
    assert torch.equal(a, b) and not torch.equal(a, c)  # door placement is resampled from robosuite's rng


def test_bad_input_fails_early(envs):
    env = envs["Door"]
    td = env.reset()
    bad = _hold(env)[0]
    bad[0] = float("nan")
    t0 = env.sim.robot.data.time
    with pytest.raises(ValueError, match="NaN"):
        env.step(td.set("action", bad))
    assert env.sim.robot.data.time == t0  # refused before any physics step
    with pytest.raises(ValueError, match="choices"):
        make_robosuite_env("Lift", mode="admittance", action_horizon=2)
    with pytest.raises(ValueError, match="choices"):
        make_robosuite_env("Door", mode="impedance", action_horizon=2)
    cfg = RobosuiteConfig.load("Wipe")
    with pytest.raises(ValueError, match="workspace_low"):
        dataclasses.replace(cfg, workspace_low=(1.0, 0.0, 0.0), workspace_high=(0.0, 1.0, 1.0))
    with pytest.raises(ValueError, match="control_freq"):
        dataclasses.replace(cfg, robosuite_kwargs={"control_freq": 20})
    with pytest.raises(ValueError, match="mass"):
        dataclasses.replace(cfg, admittance=dict(cfg.admittance, mass=-1.0))

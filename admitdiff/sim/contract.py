"""The robot contract: what ``sim.executor.Executor`` needs of a robot and of the sim around it.

Any robot the executor drives implements :class:`ExecutionRobot` (our MuJoCo UR5e + LEAP, ``sim.robot.Robot``;
robosuite's UR5e, ``envs.robosuite_env.RobosuiteRobot``; a real UR5e + LEAP Hand later) and lives in a sim that
implements :class:`ExecutionSim`. The executor uses nothing else: no private field, no MuJoCo array.

Per policy step the executor interpolates the segment (a :class:`Segment`) and hands it to ONE call,
:meth:`ExecutionSim.run_segment`, which at each physics step reads :meth:`ExecutionRobot.wrench`, runs the
admittance law (``control.admittance_numba.substep``) on the executor's state, sends ONE
:meth:`ExecutionRobot.command` and advances one physics step (``sim.step(1)``). :func:`run_segment_stepwise`
is that loop written through the contract's calls (robosuite's sim uses it: its step is Python anyway); our
MuJoCo sims run the same steps in one compiled call (``sim.kernels.run_segment``), to the same numbers. The
robot does its own limits (workspace box, Cartesian speed limits, finger range) and the sim runs the robot's
control, the physics, the F/T filter and the task's per-step hook.

Frames and units (``admitdiff.keys``): world frame, m, rad, N, N·m; quaternions (w, x, y, z); the wrench is
the one BY the environment ON the hand (the FORCE SIGN), filtered as the sensor's low-pass says. A robot whose
fingers are not joint angles (robosuite's gripper: closure fractions) says so in its ``finger_range``.

Both are ``typing.Protocol`` classes marked ``runtime_checkable``: ``isinstance(robot, ExecutionRobot)`` checks
that every member exists (not its signature); ``tests/test_contract.py`` checks both robots.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from admitdiff import keys
from admitdiff.control import admittance_numba as anb

# SegmentResult.flags: how many substeps each limit acted (the law's three, then the robot's workspace clamp)
FLAG_NAMES = keys.LIMIT_NAMES


@dataclass
class Segment:
    """One policy step to track: the desired values at its n substep times (world frame, SI) and the law."""

    pos: np.ndarray      # (n, 3) m, p_d
    vel: np.ndarray      # (3,) m/s, v_d (the segment's slope; a_d = 0)
    quat: np.ndarray     # (n, 4) w x y z, unit
    fingers: np.ndarray  # (n, 16) finger targets
    force: np.ndarray    # (n, 3) N, F_d
    law: np.ndarray      # (4, 3) ``control.admittance_numba.pack_law``
    law_dt: float        # s, the law's step
    admit: bool          # False: track p_d (position mode), the law's state untouched


@dataclass
class SegmentResult:
    """Per-substep traces of a :class:`Segment` (each (n, 3), world frame) and the limit counts."""

    force: np.ndarray    # N, the filtered F the law read at each substep
    pos_cmd: np.ndarray  # m, the robot's target after its workspace clamp
    pos: np.ndarray      # m, the EE position after the physics step
    flags: np.ndarray    # (4,) int64, FLAG_NAMES order


def nonfinite_error(force: np.ndarray, pos_d: np.ndarray) -> FloatingPointError:
    """The error of a law whose state became non-finite (the force it read, the p_d of that substep)."""
    return FloatingPointError(f"admittance state became non-finite (F={np.asarray(force)[:3]}, p_d={pos_d})")


def new_result(n: int) -> SegmentResult:
    """Empty traces for ``n`` substeps, zero counts."""
    return SegmentResult(np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3)), np.zeros(4, np.int64))


def run_segment_stepwise(sim: "ExecutionSim", seg: Segment, p: np.ndarray, v: np.ndarray) -> SegmentResult:
    """:meth:`ExecutionSim.run_segment` through the contract's calls, one physics step at a time: what every
    implementation computes (robosuite's sim runs it; ``tests/test_contract.py`` holds our compiled loop to it)."""
    r = sim.robot
    n = seg.pos.shape[0]
    out = new_result(n)
    for k in range(n):
        f = r.wrench()
        if not anb.substep(k, seg.admit, p, v, f, seg.force, seg.pos, seg.vel, seg.law, seg.law_dt, out.flags,
                           out.force, out.pos_cmd):
            raise nonfinite_error(f, seg.pos[k])
        out.flags[3] += r.command(out.pos_cmd[k], seg.quat[k], seg.fingers[k])
        out.pos_cmd[k] = r.target_pos  # after the robot's workspace clamp
        sim.step(1)
        out.pos[k] = r.ee_pos()
    return out


@runtime_checkable
class ExecutionRobot(Protocol):
    """Readings, limits and the one command of a Cartesian-controlled arm with a hand and a wrist F/T sensor."""

    # --- limits (read-only) ---
    @property
    def finger_range(self) -> np.ndarray:
        """(16, 2) [low, high] of each finger target, keys.FINGER_JOINTS order (rad on the LEAP hand)."""

    @property
    def workspace(self) -> tuple[np.ndarray, np.ndarray]:
        """(low (3,), high (3,)) m, world: the box the EE target is clamped to."""

    @property
    def max_speed_m_s(self) -> float:
        """m/s: the commanded EE position moves toward the target at most this fast."""

    @property
    def max_ang_speed_rad_s(self) -> float:
        """rad/s: the commanded EE orientation turns toward the target at most this fast."""

    @property
    def control_dt_s(self) -> float:
        """s: one control (= physics) step; ``ExecutionSim.step(1)`` advances this long."""

    # --- readings ---
    def ee_pos(self) -> np.ndarray:
        """(3,) m, world: the EE (F/T site) position now. May be a live view: copy it to keep it."""

    def ee_mat(self) -> np.ndarray:
        """(3, 3) world: the EE (F/T site) rotation now, columns = the EE axes."""

    def fingers(self) -> np.ndarray:
        """(16,) the finger positions in the units of ``finger_range``, keys.FINGER_JOINTS order."""

    def wrench(self, frame: str = "world") -> np.ndarray:
        """(6,) [F N | τ N·m] the filtered wrench BY the environment ON the hand (FORCE SIGN), a copy."""

    @property
    def target_pos(self) -> np.ndarray:
        """(3,) m, world: the EE target of the last :meth:`command`, after the workspace clamp."""

    # --- the command ---
    def command(self, pos: np.ndarray, quat: np.ndarray, fingers: np.ndarray) -> bool:
        """Set the EE target (pos (3,) m, quat (4,) w x y z, world) and the finger targets (16,), tracked from
        the next physics step on. The robot clamps the position to ``workspace`` and the fingers to
        ``finger_range`` and normalizes the quaternion; it raises ``ValueError`` (nothing set) on a NaN/inf or
        a zero quaternion. Returns True if the workspace clamp acted."""


@runtime_checkable
class ExecutionSim(Protocol):
    """The sim around an :class:`ExecutionRobot`: the robot, and one way to advance time."""

    @property
    def robot(self) -> ExecutionRobot:
        """The robot the executor commands."""

    def step(self, n: int = 1) -> None:
        """Advance ``n`` physics steps: the robot's control toward its targets, the physics, the F/T filter
        and whatever per-step bookkeeping the task has."""

    def run_segment(self, seg: Segment, p: np.ndarray, v: np.ndarray) -> SegmentResult:
        """Track one policy step: per substep k, the filtered wrench (``robot.wrench()[:3]``) into the trace,
        the admittance law (``control.admittance_numba.substep``) advancing the compliant point ``p`` (3,) m
        and its velocity ``v`` (3,) m/s in place (position mode: the command is ``seg.pos[k]``), ONE
        ``robot.command(cmd, seg.quat[k], seg.fingers[k])``, the clamped target into the trace, ``step(1)``,
        the EE position into the trace: the same numbers as :func:`run_segment_stepwise`. Raises
        FloatingPointError (:func:`nonfinite_error`) when the law's state becomes non-finite, before that
        substep's command."""

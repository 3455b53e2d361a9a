"""The robot contract: what ``sim.executor.Executor`` needs of a robot and of the sim around it.

Any robot the executor drives implements :class:`ExecutionRobot` (our MuJoCo UR5e + LEAP, ``sim.robot.Robot``;
robosuite's UR5e, ``envs.robosuite_env.RobosuiteRobot``; a real UR5e + LEAP Hand later) and lives in a sim that
implements :class:`ExecutionSim`. The executor uses nothing else: no private field, no MuJoCo array.

Per physics step the executor reads :meth:`ExecutionRobot.wrench`, runs its admittance law, sends ONE
:meth:`ExecutionRobot.command` and calls ``sim.step(1)``; the robot does its own limits (workspace box,
Cartesian speed limits, finger range) and the sim runs the robot's control, the physics and the F/T filter.

Frames and units (``admitdiff.keys``): world frame, m, rad, N, N·m; quaternions (w, x, y, z); the wrench is
the one BY the environment ON the hand (the FORCE SIGN), filtered as the sensor's low-pass says. A robot whose
fingers are not joint angles (robosuite's gripper: closure fractions) says so in its ``finger_range``.

Both are ``typing.Protocol`` classes marked ``runtime_checkable``: ``isinstance(robot, ExecutionRobot)`` checks
that every member exists (not its signature); ``tests/test_contract.py`` checks both robots.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np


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

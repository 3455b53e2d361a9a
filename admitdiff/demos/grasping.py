"""Shared phases of the grasping demonstrators (insertion, wipe, draw): pick a spool-grip tool with the side
grasp of ``sim.tasks.tools``, carry it, and bring its working end down onto a surface with a guarded move.

Phases (canonical names of ``demos.base``): reach → grasp → lift → approach → contact → manipulate → release.
This module implements reach, grasp, lift and the start of approach; each task's demonstrator adds its own
approach target, contact detection, manipulation and release.

    reach    turn the hand into the side grasp (palm normal +x, fingers −y, ``tools.GRASP_QUAT``) at a safe height,
             fingers open, then come down behind the tool (``PRE_GRASP_BACK_M`` on the −x side of the grasp pose)
    grasp    move +x until the cage's centre line is on the tool's axis (the visible grip datum, ``object_state``),
             close the mcp joints first and then pip and dip (the fingers sweep around the shaft instead of
             pushing it away), wait for the finger servos (time constant ~0.7 s)
    lift     raise the tool; the tool slides a few mm down until its upper collar rests on the index finger

The demonstrator reads only what a teleoperator sees: the tool's pose (``object_state``), the hand's own pose
and fingers, and the wrench. It never reads hidden parameters (surface height errors, friction, stiffness).
"""

from __future__ import annotations

import numpy as np

from admitdiff import keys
from admitdiff.demos.base import Demonstrator
from admitdiff.sim.tasks import tools

GRASP_PHASES = ("reach", "grasp", "lift", "approach", "contact", "manipulate", "release")
SAFE_ABOVE_M = 0.12          # m, height above the grasp pose where the hand turns into the side grasp
PRE_GRASP_BACK_M = 0.07      # m, the hand comes down this far behind (−x) the grasp pose, fingers open
CLOSE_MCP_S = 0.6            # s, mcp joints close first
CLOSE_DISTAL_S = 0.8         # s, then pip and dip
CLOSE_WAIT_S = 0.8           # s, finger servos settle
LIFT_M = 0.07                # m
RELEASE_PRESS_M = 0.003      # m, p_d below the measured EE while the hand opens


class GraspingDemonstrator(Demonstrator):
    """Base of the tool demonstrators. Subclasses call ``plan_pick(obs)`` in ``begin`` and ``pick_update(obs)``
    at the start of ``update`` (it returns True while it is still handling reach/grasp/lift)."""

    phase_names = GRASP_PHASES
    force_phase = "manipulate"    # every tool task presses along world z while manipulating
    force_axis = 2
    datum_slice = slice(0, 3)     # where the tool's grip datum (x, y, z) sits in object_state

    # ------------------------------------------------------------------ pick
    def plan_pick(self, obs) -> None:
        self._released = False
        self.hand_yaw = 0.0
        datum = obs[keys.OBJECT_STATE][self.datum_slice].copy()
        self.notes["tool_start_m"] = datum.tolist()
        # posture noise: one offset per joint shared by the three fingers and none on abduction or the thumb. The cage
        # is sensitive (notes: +0.08 rad lost a marker): a finger curled tighter than its neighbours presses the
        # shaft alone and chatters on it (measured: the middle finger flicking and spinning the plug 100 deg).
        off = self.posture(np.zeros(4)) * 0.5
        off[1] = 0.0
        self.cage = tools.CAGE.copy()
        for f in (slice(0, 4), slice(4, 8), slice(8, 12)):
            self.cage[f] += off
        g = tools.grasp_ee_pos(datum, 0.0)
        self.grasp_pos = g + self.offset(self.noise.align_std_m)
        q = tools.grasp_quat(0.0)
        above = g + [-PRE_GRASP_BACK_M, 0.0, SAFE_ABOVE_M] + self.offset(self.noise.pos_std_m)
        self.move(1.8, pos=above, quat=q, fingers=tools.OPEN_HAND)
        self.move(1.0, pos=g + [-PRE_GRASP_BACK_M, 0.0, 0.0] + self.offset(self.noise.pos_std_m))
        self._stage = 0

    def pick_update(self, obs) -> bool:
        """Advance reach → grasp → lift; returns False once the tool is lifted (phase 'approach' entered)."""
        if self.phase == "reach":
            self.set_phase("grasp")
            self.move(1.0, pos=self.grasp_pos)
            mcp = self.fingers.copy()
            mcp[[0, 4, 8]] = self.cage[[0, 4, 8]]
            self.move(CLOSE_MCP_S, fingers=mcp, noisy_time=False)
            self.move(CLOSE_DISTAL_S, fingers=self.cage, noisy_time=False)
            self.hold(CLOSE_WAIT_S)
            return True
        if self.phase == "grasp":
            self.set_phase("lift")
            self.z_before_lift = float(obs[keys.OBJECT_STATE][self.datum_slice][2])
            self.move(0.9, pos=self.pos + [0.0, 0.0, LIFT_M])
            self.hold(0.2)
            return True
        if self.phase == "lift":
            z = float(obs[keys.OBJECT_STATE][self.datum_slice][2])
            self.notes["lifted_m"] = z - self.z_before_lift
            self.notes["in_hand_offset_m"] = self.tool_offset(obs).tolist()
            self.set_phase("approach", pause=False)
            return False
        return False

    # ------------------------------------------------------------------ helpers
    def tool_offset(self, obs) -> np.ndarray:
        """(3,) m, world: the tool's grip datum minus the measured EE position (how it actually sits in the hand)."""
        return obs[keys.OBJECT_STATE][self.datum_slice] - obs[keys.EE_POS]

    def release_moves(self, obs, hand_yaw: float, hold_force_n: float = 1.0) -> None:
        """Let go of the tool where it is: p_d just below the measured EE position with a light F_d_z (the tool stays pressed
        on its surface; the previous p_d may lie centimetres away, where the admittance law would carry the tool),
        open the hand, wait for the fingers (time constant ~0.7 s: backing off with half-open fingers drags the
        tool along), then back off along the palm's −normal and rise, with F_d = 0."""
        # 3 mm below the measured EE: the arm lags its command under load, so p_d at the EE itself would let the
        # hand rise a few mm as the force fades, and the index finger would lift the tool by its upper collar
        self.move(0.4, pos=obs[keys.EE_POS] - [0.0, 0.0, RELEASE_PRESS_M], force=np.array([0.0, 0.0, hold_force_n]),
                  noisy_time=False)
        self.move(0.8, fingers=tools.OPEN_HAND, noisy_time=False)
        self.hold(1.0)
        back = tools.rot_z(hand_yaw) @ np.array([-1.0, 0.0, 0.0])
        # straight back first: rising at once would catch the upper collar on the open index finger
        self.move(0.8, pos=self.pos + 0.06 * back, force=np.zeros(3))
        self.move(0.5, pos=self.pos + [0.0, 0.0, 0.03])

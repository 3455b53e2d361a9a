"""Drawer demonstrator: pre-shape index and middle fingers into a hook, lower them behind the bar handle, curl
the distal joints under it, take up the slack, pull the drawer toward the robot with a steady force, let go.

Phases: reach (shape the hand at once and move high over the gap behind the bar) → hook (wait until the hook
has formed, ``SETTLED_RAD``: the LEAP fingers need ~2 s; go straight down into the gap; guarded descent until
the palm side of the proximal phalanges rests on the bar, F_z > ``TOUCH_N``; lift a few mm and curl the distal
joints under the bar) → contact (move
−X until the hanging phalanges touch the bar, F_x > ``ENGAGE_N``) → manipulate (p_d moves −X at ~5 cm/s with
F_d_x = +``PULL_N`` (the expected reaction, FORCE SIGN of keys: env on hand) until the visible opening reaches
``OPEN_FRACTION`` of the travel) → release (F_d → 0, slack, uncurl, lift).

Hook posture (rad, LEAP joint order mcp, rot, pip, dip): index and middle (0.2, 0, 1.4, 0) while lowering, dip
0.7 when hooked; the ring finger is lifted (mcp −0.3) so it passes over the drawer front and the cabinet; the
thumb stays at zero beside the palm, behind the bar.
"""

from __future__ import annotations

import numpy as np

from admitdiff import keys
from admitdiff.demos.base import Demonstrator
from admitdiff.sim.tasks.drawer import CLOSED_FRONT_XY, OPENING

_IF, _MF, _RF = slice(0, 4), slice(4, 8), slice(8, 12)
PRE_HOOK = np.zeros(keys.FINGER_DIM)
PRE_HOOK[_IF] = PRE_HOOK[_MF] = (0.2, 0.0, 1.4, 0.0)
PRE_HOOK[_RF] = (-0.3, 0.0, 0.0, 0.0)
HOOK = PRE_HOOK.copy()
HOOK[_IF.start + 3] = HOOK[_MF.start + 3] = 0.7

# Where the bar sits in the hook, relative to ft_site (world axes, home orientation), measured in the scene:
BAR_AHEAD_M = 0.065     # bar axis ahead of ft_site along +x: between the palm front and the hanging phalanges
BAR_SIDE_M = 0.01       # ft_site this far to −y of the bar centre: index + middle centred on the bar
TOUCH_ABOVE_M = 0.053   # ft_site height above the bar axis when the proximal phalanges rest on the bar

SETTLED_RAD = 0.06      # rad, largest index/middle joint error at which the hook counts as formed
HOOK_JOINTS = [0, 2, 3, 4, 6, 7]   # index and middle mcp, pip, dip
ENTRY_ABOVE_M = 0.11    # ft_site height above the touch pose where the hanging fingertips clear the bar
TOUCH_N = 2.5           # N, F_z that ends the guarded descent
DESCENT_M_S = 0.015     # m/s
LIFT_AFTER_TOUCH_M = 0.004
ENGAGE_N = 1.5          # N, F_x that says the fingers have taken up the slack
ENGAGE_M_S = 0.02       # m/s
PULL_N = 4.5            # N, desired reaction F_x while pulling (the drawer's friction), times the episode's factor
PULL_M_S = 0.05         # m/s, nominal pull speed
OPEN_FRACTION = 0.92    # stop pulling at this fraction of the travel (success needs 0.8)


class DrawerDemonstrator(Demonstrator):
    task_name = "drawer"
    phase_names = ("reach", "hook", "contact", "manipulate", "release")
    force_phase = "manipulate"   # the steady pull
    force_axis = 0

    def begin(self, obs):
        p = self.task.p
        x0, y0 = obs[keys.OBJECT_STATE][CLOSED_FRONT_XY]            # visible drawer pose
        self.bar = np.array([x0, y0, 0.0]) + self.task.handle_local()   # nominal bar axis centre, world
        self.touch = self.bar + [-BAR_AHEAD_M, -BAR_SIDE_M, TOUCH_ABOVE_M]
        n = self.noise
        # posture noise: one offset shared by index and middle, so both phalanges meet the bar together, and
        # none on their abduction (rot) joints: a finger that meets the bar alone, or abducted on the edge of
        # its phalanx, rocks on the rot joint and the pull force chatters at 35-45 Hz (measured: trace std
        # 0.4-0.8 N instead of 0.15 N)
        self.pre_hook = self.posture(PRE_HOOK)
        self.pre_hook[_MF] = self.pre_hook[_IF]
        self.pre_hook[[_IF.start + 1, _MF.start + 1]] = 0.0
        self.hook = self.pre_hook + (HOOK - PRE_HOOK)    # same per-joint offsets, distal joints curled
        self.pull_speed = PULL_M_S / self.time_factor()
        self.pull_force = PULL_N * self.force_scale
        self.travel = p["drawer_travel_m"]
        # the hanging phalanges reach 13 cm below ft_site and fit the 5.2 cm gap behind the bar with ~6 mm to
        # spare on each side: come in high, align over the gap, then go straight down into it
        self.align = self.offset(n.align_std_m)
        self.step_to(fingers=self.pre_hook)    # shape the hand at once: the fingers need ~2 s to get there
        self.move(1.1, pos=self.touch + [0.0, 0.0, ENTRY_ABOVE_M + 0.03] + self.offset(n.pos_std_m))
        self.move(0.6, pos=self.touch + [0.0, 0.0, ENTRY_ABOVE_M] + self.align)
        self._steps = 0
        self._released = False

    def update(self, obs):
        F = obs[keys.WRENCH][:3]
        dt = keys.POLICY_DT
        self._steps += 1
        if self.phase == "reach":
            # enter the gap only with the hook formed (the teleoperator watches the hand)
            err = np.abs(obs[keys.FINGERS] - self.pre_hook)[HOOK_JOINTS].max()
            if err < SETTLED_RAD or self._steps > 30:
                self.notes["hook_posture_error_rad"] = float(err)
                self._enter("hook")
                self.move(0.9, pos=self.touch + [0.0, 0.0, 0.012] + self.align)
            else:
                self.hold(keys.POLICY_DT)
        elif self.phase == "hook":
            if F[2] > TOUCH_N or self.pos[2] < self.touch[2] - 0.02 or self._steps > 60:
                self.notes["touch_z_m"] = float(obs[keys.EE_POS][2])
                self.notes["touch_found"] = bool(F[2] > TOUCH_N)
                self.move(0.4, pos=self.pos + [0.0, 0.0, LIFT_AFTER_TOUCH_M], fingers=self.hook)
                self.hold(0.3)      # the distal joints curl (finger time constant ~0.7 s)
                self._enter("contact")
            else:
                self.step_to(pos=self.pos - [0.0, 0.0, DESCENT_M_S * dt])
        elif self.phase == "contact":
            if F[0] > ENGAGE_N or self._steps > 15:
                self.notes["engaged"] = bool(F[0] > ENGAGE_N)
                self.x_engaged = self.pos[0]
                self._enter("manipulate", pause=False)
                self.update(obs)
            else:
                self.step_to(pos=self.pos - [ENGAGE_M_S * dt, 0.0, 0.0])
        elif self.phase == "manipulate":
            opening = obs[keys.OBJECT_STATE][OPENING]
            pulled = self.x_engaged - self.pos[0]
            if opening >= OPEN_FRACTION * self.travel or pulled > self.travel + 0.03:
                self.notes["pull_opening_m"] = float(opening)
                self.hold(0.2)
                self._enter("release")
                return
            force = self.force.copy()
            force[0] = min(self.pull_force, force[0] + self.pull_force / 5)   # ramp over 0.5 s
            self.step_to(pos=self.pos - [self.pull_speed * dt, 0.0, 0.0], force=force)
        elif self.phase == "release":
            if self._released:
                self.done = True
                return
            self.move(0.3, pos=self.pos + [0.008, 0.0, 0.0], force=np.zeros(3))
            self.move(0.4, fingers=self.pre_hook)
            self.move(0.6, pos=self.pos + [0.0, 0.0, 0.08])
            self._released = True

    def _enter(self, phase: str, pause: bool = True) -> None:
        self._steps = 0
        self.set_phase(phase, pause=pause)

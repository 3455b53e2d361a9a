"""Insertion demonstrator: pick the plug out of its dock (``demos.grasping``), turn it so its square prong lines
up with the socket's square hole, bring its tip over the blue tape, touch down, search for the hole with a
spiral under a light F_d_z, and seat it.

Phases: reach → grasp → lift (``demos.grasping``) → approach (hand yaw ψ = the prong-to-hole heading error
modulo 90°, the visible plug yaw measured again after the turn and corrected; the visible prong tip 1.5 cm above
the tape's centre, with the measured tip offset) → contact (descend at 1 cm/s until F_z > ``CONTACT_N``) →
manipulate (search: F_d_z ramps to ``SEARCH_N``; the tip is steered along an Archimedean spiral about the tape's
centre, pitch ``SPIRAL_PITCH_M``, ``SPIRAL_M_S`` along the path, out to ``SPIRAL_MAX_M``, because the hole is a
few mm off the tape (hidden): each step p_d goes where the measured tip offset puts the tip on the spiral (at
most ``TIP_STEP_M``), the hand's yaw follows the hole's heading, and lateral contact forces are left to the
admittance law (F_d_x = F_d_y = 0). The prong drops into the hole when it passes over it: the visible insertion
depth exceeds ``DROP_M``. Seat: F_d_z ramps to ``SEAT_N``, p_d goes down with the prong and its xy follows the
measured EE until the visible depth reaches the seated depth) → release (``demos.grasping``: the plug stays in
the socket).
"""

from __future__ import annotations

import math

import numpy as np

from admitdiff import keys
from admitdiff.demos.grasping import GraspingDemonstrator
from admitdiff.sim.tasks import tools
from admitdiff.sim.tasks.insertion import BOARD_YAW, INSERTION_DEPTH, MARK_XY, PLUG_DATUM, PLUG_YAW, PRONG_TIP

CONTACT_N = 2.0            # N
DESCENT_M_S = 0.01         # m/s
ABOVE_M = 0.015            # m, prong tip above the nominal board top before the guarded descent
SEARCH_N = 1.5             # N, F_d_z while searching: the board's friction (<= 1 N) must not drag the tip around
SEAT_N = 8.0               # N, F_d_z while seating
SPIRAL_PITCH_M = 0.0015    # m per turn (the hole is 1 mm wider than the prong on each side)
SPIRAL_M_S = 0.008         # m/s along the spiral
SPIRAL_MAX_M = 0.0065      # m, the hidden offset is at most 4 mm per axis (5.7 mm radially)
TIP_STEP_M = 0.002         # m, largest correction of p_d toward the spiral point per step (tip error, visible)
YAW_GAIN = 0.3             # per step: fraction of the visible prong heading error turned by the hand ...
YAW_STEP_RAD = 0.02        # ... at most this much per step
DROP_M = 0.002             # m, visible insertion depth that says the prong is in the hole
SEAT_S = 2.5               # s, time allowed to seat


class InsertionDemonstrator(GraspingDemonstrator):
    task_name = "insertion"
    datum_slice = PLUG_DATUM

    def begin(self, obs):
        self.plan_pick(obs)
        self._stage_a = 0
        p = self.task.p
        self.seated_depth = p["prong_length_m"] - p["seat_tolerance_m"]

    def _yaw_error(self, s) -> float:
        """Heading the prong must still turn to match the hole (modulo 90°, the square's symmetry), rad."""
        e = float(s[BOARD_YAW] - s[PLUG_YAW])
        return float((e + math.pi / 4) % (math.pi / 2) - math.pi / 4)

    def update(self, obs):
        if self.pick_update(obs):
            return
        s = obs[keys.OBJECT_STATE]
        if self.phase == "approach":
            self._approach(obs, s)
            self._stage_a += 1
            return
        self._steps += 1
        depth = float(s[INSERTION_DEPTH])
        if self.phase == "contact":
            self._contact(obs, s, depth)
        elif self.phase == "manipulate":
            self._manipulate(obs, s, depth)
        elif self.phase == "release":
            if self._released:
                self.done = True
                return
            self.release_moves(obs, self.hand_yaw)
            self._released = True

    def _approach(self, obs, s) -> None:
        """Carry the plug over the tape (stage 0), correct its heading in hand (1), put the measured tip over the
        tape's centre and start the descent (2)."""
        mark, tip = s[MARK_XY], s[PRONG_TIP]
        top = self.task.p["socket_height_m"]                # nominal board top (the true one is hidden)
        if self._stage_a == 0:                          # turn and carry with the nominal in-hand offset
            self.hand_yaw = self._yaw_error(s)
            datum_above_tip = s[PLUG_DATUM][2] - s[PRONG_TIP][2]
            tgt = np.array([mark[0], mark[1], top + datum_above_tip + ABOVE_M + 0.03])
            self.move(1.6, pos=tools.grasp_ee_pos(tgt, self.hand_yaw) + self.offset(self.noise.pos_std_m),
                      quat=tools.grasp_quat(self.hand_yaw))
            self.hold(0.3)
        elif self._stage_a == 1:                        # correct the heading the plug actually has in hand
            err = self._yaw_error(s)
            self.notes["yaw_error_after_turn_rad"] = err
            self.hand_yaw += err
            self.step_to(quat=tools.grasp_quat(self.hand_yaw))
            self.hold(0.4)
        else:                                           # measured tip: put it over the tape's centre
            off = tip - obs[keys.EE_POS]
            self.notes["yaw_error_before_descent_rad"] = self._yaw_error(s)
            tgt = np.array([mark[0], mark[1], top + ABOVE_M])
            self.move(0.9, pos=tgt - off + self.offset(self.noise.align_std_m))
            self.hold(0.2)
            self.set_phase("contact")
            self._steps = 0

    def _contact(self, obs, s, depth: float) -> None:
        """Descend until the wrist feels the board (or the prong drops into the hole), then start the spiral."""
        F, dt = obs[keys.WRENCH][:3], keys.POLICY_DT
        mark, tip = s[MARK_XY], s[PRONG_TIP]
        if F[2] > CONTACT_N or depth > DROP_M or self._steps > 60:
            self.notes["contact_found"] = bool(F[2] > CONTACT_N)
            self.notes["depth_at_contact_m"] = depth
            self.notes["tip_to_mark_at_contact_m"] = (tip[:2] - mark).tolist()
            self.set_phase("manipulate", pause=False)
            self.center = mark.copy()                   # spiral about the tape's centre
            self.theta = 0.0
            self.seating = depth > DROP_M
            self._steps = 0
            self.update(obs)
        else:
            self.step_to(pos=self.pos - [0.0, 0.0, DESCENT_M_S * dt])

    def _manipulate(self, obs, s, depth: float) -> None:
        """Spiral search about the tape's centre under a light press; once the prong drops, seat it and release."""
        dt, tip = keys.POLICY_DT, s[PRONG_TIP]
        force = self.force.copy()
        # keep the prong square with the hole while it slides (friction turns the plug a little in the cage)
        self.hand_yaw += float(np.clip(YAW_GAIN * self._yaw_error(s), -YAW_STEP_RAD, YAW_STEP_RAD))
        quat = tools.grasp_quat(self.hand_yaw)
        if not self.seating:
            force[2] = min(SEARCH_N * self.force_scale, force[2] + SEARCH_N / 3)
            if depth > DROP_M:
                self.seating = True
                self._steps = 0
                self.notes["found_at_spiral_radius_m"] = self._radius()
                self.step_to(force=force, quat=quat)
                return
            if self._radius() > SPIRAL_MAX_M:           # not found: start over from the centre
                self.notes["spiral_restarts"] = self.notes.get("spiral_restarts", 0) + 1
                self.theta = 0.0
                if self.notes["spiral_restarts"] > 2:
                    self.set_phase("release")
                    self.step_to(force=np.zeros(3))
                    return
            self.theta += SPIRAL_M_S * dt / max(self._radius(), 0.001)
            r = self._radius()
            want = self.center + r * np.array([math.cos(self.theta), math.sin(self.theta)])
            # place p_d where the measured tip offset puts the tip on the spiral, from the measured EE position
            # (no accumulation: a tip caught on the hole's edge must not wind p_d up into a large force)
            pos = self.pos.copy()
            pos[:2] = obs[keys.EE_POS][:2] + np.clip(want - tip[:2], -TIP_STEP_M, TIP_STEP_M)
            self.step_to(pos=pos, force=force, quat=quat)
            return
        # seating: press harder, let p_d follow the prong down, and let the hole centre the plug: p_d's xy follows
        # the measured EE (no lateral spring pulling the prong against a wall, where it would tilt and wedge)
        force[:2] = 0.0
        force[2] = min(SEAT_N * self.force_scale, force[2] + SEAT_N / 5)
        pos = self.pos.copy()
        pos[:2] = obs[keys.EE_POS][:2]
        if depth < self.seated_depth:
            pos[2] -= 0.01 * dt
        if depth >= self.seated_depth + 0.0005 or self._steps * dt > SEAT_S:
            self.notes["depth_at_release_m"] = depth
            self.hold(0.2)
            self.set_phase("release")
        self.step_to(pos=pos, force=force, quat=quat)

    def _radius(self) -> float:
        return SPIRAL_PITCH_M * self.theta / (2 * math.pi)

"""Scripted compliant demonstrator of robosuite's own ``Wipe`` (``robosuite:wipe``, UR5e + wiping tool).

robosuite lays 100 dirt markers along a random path on the table; success (robosuite's ``_check_success``) is
every marker wiped, a marker being wiped when it lies under the tool's pad while the tool touches something.
The demonstrator wipes the way a person with a sponge does, from what it sees:

    reach       over the first marker of the path, at ``hover_m`` above the table
    contact     guarded descent (``descend_m_s``) until the measured push reaches ``touch_n``; the height
                where it touched becomes the desired height p_d, and F_d ramps to ``press_n``
    manipulate  one decision per 10 Hz step: move the pad toward the next dirt still on the table (the mean
                of the next ``NEXT_DIRT`` unwiped markers, the entries of ``object_state`` a policy sees too),
                at most ``speed_m_s``, pressing with F_d; until no dirt is left, or no marker was wiped for
                ``stall_s`` (then it gives up: a failed demonstration, kept and marked)
    release     F_d to 0 and lift by ``hover_m``

Pressing is the admittance law's: F_d = (0, 0, press) N (FORCE SIGN of ``admitdiff.keys``: pushing on the table
reads F_z > 0) with p_d at the touched height, so the arm regulates the contact force, not a depth.
The pad is turned level while reaching (robosuite's joint noise starts it tilted; see ``_level_quat``).
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from admitdiff import geometry_np as gnp
from admitdiff import keys
from admitdiff.demos.base import Demonstrator
from admitdiff.envs.robosuite_env import NEXT_DIRT, WIPE_NEXT_DIRT, WIPE_PROPORTION


class RobosuiteWipeDemonstrator(Demonstrator):
    """Wipes robosuite's dirt path (see the module docstring). Lengths m, forces N, speeds m/s, times s."""

    task_name = "robosuite:wipe"
    phase_names: ClassVar[tuple[str, ...]] = ("reach", "contact", "manipulate", "release")
    force_phase = "manipulate"
    force_axis = 2

    hover_m = 0.04         # above the table while reaching and after release
    reach_speed_m_s = 0.15
    descend_m_s = 0.05     # guarded descent, 5 mm per step
    touch_n = 3.0          # a push this large (F_z, N) is the table
    press_n = 10.0         # F_d during wiping (x the episode's force_scale), within robosuite's 0.5-60 N band
    speed_m_s = 0.08       # wiping speed, m/s (x 1 / the episode's time factor)
    stall_s = 4.0          # no marker wiped for this long: give up
    max_descent_m = 0.15   # below the start of the descent without touching: give up

    def begin(self, obs: dict[str, np.ndarray]) -> None:
        pos, _ = self.sim.dirt_positions()                # the dirt a person sees, in the order it lies
        self.table_z = float(pos[:, 2].mean())
        self.pad_drop, self.pad_xy = self._pad_geometry()  # pad bottom below the F/T site; pad centre - site (xy)
        first = pos[0].copy()
        first[2] = self.table_z + self.pad_drop + self.hover_m
        first[:2] += self.offset(self.noise.pos_std_m)[:2] - self.pad_xy
        dist = float(np.linalg.norm(first - self.pos))
        self.move(max(1.0, dist / self.reach_speed_m_s), pos=first, quat=self._level_quat())
        self.press = np.array([0.0, 0.0, self.press_n * self.force_scale])
        self.speed = self.speed_m_s / self.time_factor()
        self.descent_start = first[2]

    def _level_quat(self) -> np.ndarray:
        """(4,) wxyz: the current orientation turned by the smallest rotation that makes the pad's face level.

        robosuite's joint noise starts the pad tilted by a few degrees; robosuite counts a marker as wiped only
        where the pad's face is below the marker's centre (a plane test on the pad's corners), so a tilted pad
        wipes with one edge only. A person holds a sponge flat."""
        n = self._pad_normal()
        target = np.array([0.0, 0.0, np.sign(n[2]) or 1.0])
        axis = np.cross(n, target)
        s, c = float(np.linalg.norm(axis)), float(n @ target)
        if s < 1e-12:
            return self.quat.copy()
        turn = gnp.rotvec_to_quat(axis / s * np.arctan2(s, c))          # world frame: R' = Q R
        return gnp.quat_normalize(gnp.quat_mul(turn, self.quat))

    def _pad_normal(self) -> np.ndarray:
        """(3,) world: the thickness axis of the pad's collision boxes (their local z)."""
        g = self._pad_boxes()[0]
        return self.sim.data.geom_xmat[g].reshape(3, 3)[:, 2].copy()

    def _pad_boxes(self) -> list[int]:
        import mujoco

        r, m = self.sim.robot, self.sim.model
        boxes = [g for g in range(m.ngeom) if _under(m, int(m.geom_bodyid[g]), r.ft_body)
                 and m.geom_contype[g] > 0 and m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX]
        if not boxes:
            raise RuntimeError("robosuite's wiping tool has no collision box under the F/T site")
        return boxes

    def _pad_geometry(self) -> tuple[float, np.ndarray]:
        """(depth m of the pad's lowest point below the F/T site along world z, (2,) m pad centre minus site
        in world xy), from the compiled model: the tool's collision boxes."""
        r, m, d = self.sim.robot, self.sim.model, self.sim.data
        boxes = self._pad_boxes()
        low = min(float(d.geom_xpos[g][2] - np.abs(d.geom_xmat[g].reshape(3, 3)[2]) @ m.geom_size[g]) for g in boxes)
        site = d.site_xpos[r.site]
        centre = np.mean([d.geom_xpos[g][:2] for g in boxes], axis=0)
        return float(site[2]) - low, centre - site[:2]

    def update(self, obs: dict[str, np.ndarray]) -> None:
        if self.phase == "reach":
            self.set_phase("contact")
            return self.step_to()
        if self.phase == "contact":
            return self._descend(obs)
        if self.phase == "manipulate":
            return self._wipe(obs)
        self.done = True

    def _descend(self, obs: dict[str, np.ndarray]) -> None:
        if float(obs[keys.WRENCH][2]) >= self.touch_n:
            self.notes["touch_z_m"] = float(obs[keys.EE_POS][2])
            self.pos = obs[keys.EE_POS].copy()            # p_d: where the pad met the table
            self.move(0.3, force=self.press, noisy_time=False)
            self.set_phase("manipulate", pause=False)
            self.last_wiped, self.since_progress = float(obs[keys.OBJECT_STATE][WIPE_PROPORTION]), 0
            return None
        if self.descent_start - self.pos[2] > self.max_descent_m:
            self.notes["gave_up"] = "no table within max_descent_m"
            return self._release()
        self.step_to(pos=self.pos - np.array([0.0, 0.0, self.descend_m_s * keys.POLICY_DT]))

    def _wipe(self, obs: dict[str, np.ndarray]) -> None:
        state = obs[keys.OBJECT_STATE]
        wiped = float(state[WIPE_PROPORTION])
        if wiped >= 1.0:
            return self._release()
        self.since_progress = 0 if wiped > self.last_wiped else self.since_progress + 1
        self.last_wiped = wiped
        if self.since_progress * keys.POLICY_DT >= self.stall_s:
            self.notes["gave_up"] = f"no marker wiped for {self.stall_s} s at {wiped:.2f}"
            return self._release()
        goal = state[WIPE_NEXT_DIRT].reshape(NEXT_DIRT, 3).mean(0)[:2] - self.pad_xy   # the site under which
        step = goal - self.pos[:2]                                                      # the pad covers it
        n = float(np.linalg.norm(step))
        limit = self.speed * keys.POLICY_DT
        if n > limit:
            step *= limit / n
        self.step_to(pos=np.array([self.pos[0] + step[0], self.pos[1] + step[1], self.pos[2]]))

    def _release(self) -> None:
        self.set_phase("release", pause=False)
        self.move(0.3, force=np.zeros(3), noisy_time=False)
        self.move(1.0, pos=self.pos + np.array([0.0, 0.0, self.hover_m]))


def _under(m, body: int, root: int) -> bool:
    """True if ``body`` is ``root`` or in its subtree."""
    while body > 0 and body != root:
        body = int(m.body_parentid[body])
    return body == root

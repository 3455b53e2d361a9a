"""Drawer opening (paper Sec. V-A, "Dragging (pulling)"): hook two fingers behind a bar handle and pull the
drawer toward the robot (−X) with a steady force.

Scene (primitives, world frame, the table top at z = 0)::

    drawer_cabinet (fixed): carcass box behind the drawer front (collides with the hand only)
    drawer (slide joint ``drawer_slide``, axis −x: a positive opening moves the drawer toward the robot)
      front panel box (its −x face is the "front face"), tray (visual only, inside the cabinet)
      └─ drawer_handle (fixed to the drawer; its height carries the hidden error)
           bar capsule along y, ``handle_standoff_m`` in front of the front face, + two posts to the face

Handle geometry, chosen for the LEAP hand: the hand comes from above with the palm down and the fingers along
+x. Index and middle fingers are pre-shaped into a hook (mcp ≈ 0.2, pip ≈ 1.4 rad, so the middle and distal
phalanges hang down in front of the palm) and lowered into the gap between the bar and the front face; then the
distal joints curl under the bar. LEAP fingers are about 3.5 cm thick, so the bar stands 6 cm off the face
(a 5.2 cm gap). The front panel's top edge is only ``front_top_above_handle_m`` above the bar's axis, so the
ring finger (lifted, mcp −0.3 rad) passes over the front panel and the cabinet instead of hooking.

Pulling load: the drawer resists with dry friction (``frictionloss``, N) plus viscous damping (N·s/m) on the
slide. At the demonstrator's pull speed (~5 cm/s) the steady pull is 3.8–5.3 N. With the FORCE SIGN of
``admitdiff.keys`` (force BY the environment ON the hand) pulling toward −X reads F_x ≈ +4.5 N; the paper's
−4.5 N plots the force the robot applies (the opposite sign).

Visible state (``object_state``, 3): drawer front-face x when closed and drawer centre y (m, world: the
cabinet's pose) and the opening (m). Hidden: slide friction and damping, the handle's height error and the
handle's contact stiffness (``geom_solref`` time constant).
"""

from __future__ import annotations

import mujoco
import numpy as np

from admitdiff.sim.tasks.base import Task, TaskConfig, register
from admitdiff.sim.tasks.door import _id, aim_global_camera, check_params

_REQUIRED = {
    "drawer_travel_m": "slide travel from closed to fully open, m",
    "front_width_m": "front panel width along y, m",
    "front_thickness_m": "front panel thickness along x, m",
    "front_bottom_m": "front panel bottom above the table (a gap, no table contact), m",
    "front_top_above_handle_m": "front panel top edge above the handle axis, m",
    "cabinet_depth_m": "cabinet depth along x, m",
    "drawer_mass_kg": "drawer mass, kg",
    "handle_height_m": "nominal handle axis height above the table, m",
    "handle_standoff_m": "front face to handle axis, m",
    "handle_half_length_m": "half length of the bar along y, m",
    "handle_radius_m": "bar radius, m",
    "success_fraction": "opening / travel for success",
}
_RANDOMIZED = ("drawer_x_m", "drawer_y_m", "slide_frictionloss_n", "slide_damping_ns_per_m",
               "handle_height_error_m", "handle_contact_timeconst_s")

# Collision bits: the hand and the table are contype = conaffinity = 1. Drawer parts (contype 2,
# conaffinity 1) touch the hand but never the cabinet (contype 0, conaffinity 1), so the sliding drawer
# generates no contacts of its own; the slide joint limits do that work.
_DRAWER_BITS = dict(contype=2, conaffinity=1)
_CABINET_BITS = dict(contype=0, conaffinity=1)

# ---- object_state layout (OBJECT_STATE_DIM,): the drawer as a camera sees it (indices into it) --------------
CLOSED_FRONT_XY = slice(0, 2)   # m, world: the closed drawer's front-face x and centre y (the cabinet's pose)
OPENING = 2                     # m, along the slide: 0 closed, + toward the robot (-x)
OBJECT_STATE_DIM = 3


@register
class DrawerTask(Task):
    """Hook index and middle fingers behind the bar handle and pull the drawer open to >= 80 % of its travel."""

    name = "drawer"
    object_state_dim = OBJECT_STATE_DIM   # layout: CLOSED_FRONT_XY, OPENING
    progress_index = OPENING

    def __init__(self, cfg: TaskConfig):
        super().__init__(cfg)
        self.p = check_params(cfg, _REQUIRED, _RANDOMIZED)
        if not 0 < self.p["success_fraction"] <= 1:
            raise ValueError(f"drawer params.success_fraction must be in (0, 1], got {self.p['success_fraction']}")
        lo, hi = cfg.randomization["handle_contact_timeconst_s"]
        if lo < 2 * 0.002:
            raise ValueError("drawer randomization.handle_contact_timeconst_s must be >= 0.004 s "
                             f"(two physics steps, MuJoCo's stability bound), got [{lo}, {hi}]")

    # ------------------------------------------------------------------ nominal geometry (visible design)
    def handle_local(self) -> np.ndarray:
        """Nominal bar axis centre in the drawer body frame (origin: front face centre line at the table)."""
        return np.array([-self.p["handle_standoff_m"], 0.0, self.p["handle_height_m"]])

    # ------------------------------------------------------------------ scene
    def build(self, spec: mujoco.MjSpec) -> None:
        p = self.p
        G = mujoco.mjtGeom
        t, w = p["front_thickness_m"], p["front_width_m"]
        top = p["handle_height_m"] + p["front_top_above_handle_m"]
        bottom = p["front_bottom_m"]
        depth = p["cabinet_depth_m"]
        wood = [0.6, 0.45, 0.3, 1.0]
        mid = {k: 0.5 * (lo + hi) for k, (lo, hi) in self.cfg.randomization.items()}  # reset() moves it
        base = [mid["drawer_x_m"], mid["drawer_y_m"], 0.0]
        cab = spec.worldbody.add_body(name="drawer_cabinet", pos=base)
        cab.add_geom(name="drawer_cabinet_box", type=G.mjGEOM_BOX,
                     size=[0.5 * depth, 0.5 * w + 0.02, 0.5 * top], pos=[t + 0.5 * depth, 0.0, 0.5 * top],
                     rgba=[0.45, 0.35, 0.25, 1.0], group=0, **_CABINET_BITS)
        drawer = spec.worldbody.add_body(name="drawer", pos=base)
        drawer.add_joint(name="drawer_slide", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[-1, 0, 0],
                         limited=mujoco.mjtLimited.mjLIMITED_TRUE, range=[0.0, p["drawer_travel_m"]],
                         damping=10.0, frictionloss=4.0, armature=0.05, solref_limit=[0.004, 1.0])
        drawer.add_geom(name="drawer_front", type=G.mjGEOM_BOX,
                        size=[0.5 * t, 0.5 * w, 0.5 * (top - bottom)],
                        pos=[0.5 * t, 0.0, 0.5 * (top + bottom)], mass=0.6 * p["drawer_mass_kg"],
                        rgba=wood, friction=[0.8, 0.005, 0.0001], group=0, **_DRAWER_BITS)
        # tray: visible when the drawer is open, never in contact
        tray_h = 0.5 * (top - bottom) - 0.01
        for nm, size, pos in (
            ("drawer_tray_bottom", [0.5 * depth - 0.01, 0.5 * w - 0.01, 0.004], [t + 0.5 * depth, 0.0, bottom + 0.004]),
            ("drawer_tray_left", [0.5 * depth - 0.01, 0.004, 0.5 * tray_h], [t + 0.5 * depth, 0.5 * w - 0.014, bottom + 0.5 * tray_h]),
            ("drawer_tray_right", [0.5 * depth - 0.01, 0.004, 0.5 * tray_h], [t + 0.5 * depth, -0.5 * w + 0.014, bottom + 0.5 * tray_h]),
        ):
            drawer.add_geom(name=nm, type=G.mjGEOM_BOX, size=size, pos=pos, mass=0.4 * p["drawer_mass_kg"] / 3,
                            rgba=[0.7, 0.55, 0.4, 1.0], contype=0, conaffinity=0, group=0)
        # side view (from −y, between robot and cabinet): sees the hook behind the bar and the drawer come out
        aim_global_camera(spec, pos=[0.30, -0.85, 0.40], target=[0.52, 0.0, 0.10], fovy=45.0)
        handle = drawer.add_body(name="drawer_handle", pos=list(self.handle_local()))
        r, s, hl = p["handle_radius_m"], p["handle_standoff_m"], p["handle_half_length_m"]
        steel = [0.75, 0.75, 0.78, 1.0]
        handle.add_geom(name="drawer_handle_bar", type=G.mjGEOM_CAPSULE, size=[r, 0, 0],
                        fromto=[0, -hl, 0, 0, hl, 0], mass=0.05, rgba=steel,
                        friction=[0.8, 0.005, 0.0001], group=0, **_DRAWER_BITS)
        for nm, y in (("drawer_handle_post_l", hl), ("drawer_handle_post_r", -hl)):
            handle.add_geom(name=nm, type=G.mjGEOM_CAPSULE, size=[0.75 * r, 0, 0],
                            fromto=[0, y, 0, s, y, 0], mass=0.02, rgba=steel, group=0, **_DRAWER_BITS)

    def bind(self, sim) -> None:
        m = sim.model
        J = mujoco.mjtObj
        self.cabinet_body = _id(m, J.mjOBJ_BODY, "drawer_cabinet")
        self.drawer_body = _id(m, J.mjOBJ_BODY, "drawer")
        self.handle_body = _id(m, J.mjOBJ_BODY, "drawer_handle")
        slide = _id(m, J.mjOBJ_JOINT, "drawer_slide")
        self.slide_jnt = slide
        self.slide_qadr, self.slide_dadr = int(m.jnt_qposadr[slide]), int(m.jnt_dofadr[slide])
        self.handle_geoms = [_id(m, J.mjOBJ_GEOM, n) for n in
                             ("drawer_handle_bar", "drawer_handle_post_l", "drawer_handle_post_r")]
        self.bar_geom = self.handle_geoms[0]
        self._travel = self.p["drawer_travel_m"]

    # ------------------------------------------------------------------ episode
    def reset(self, sim, rng: np.random.Generator) -> dict[str, float]:
        m, d = sim.model, sim.data
        params = self.cfg.sample(rng)
        base = np.array([params["drawer_x_m"], params["drawer_y_m"], 0.0])
        m.body_pos[self.cabinet_body] = base
        m.body_pos[self.drawer_body] = base
        h = self.handle_local()
        h[2] += params["handle_height_error_m"]                                   # hidden
        m.body_pos[self.handle_body] = h
        m.dof_frictionloss[self.slide_dadr] = params["slide_frictionloss_n"]       # hidden
        m.dof_damping[self.slide_dadr] = params["slide_damping_ns_per_m"]          # hidden
        for g in self.handle_geoms:                                                # hidden contact stiffness
            m.geom_solref[g] = [params["handle_contact_timeconst_s"], 1.0]
        d.qpos[self.slide_qadr] = 0.0
        d.qvel[self.slide_dadr] = 0.0
        mujoco.mj_forward(m, d)
        sim.robot.reset()
        return params

    def opening(self, sim) -> float:
        """How far the drawer is open, m (0 closed, ``drawer_travel_m`` fully open)."""
        return float(sim.data.qpos[self.slide_qadr])

    def object_state(self, sim) -> np.ndarray:
        s = np.empty(OBJECT_STATE_DIM)
        s[CLOSED_FRONT_XY] = sim.model.body_pos[self.drawer_body][:2]
        s[OPENING] = sim.data.qpos[self.slide_qadr]
        return s

    def success(self, sim) -> bool:
        return self.opening(sim) >= self.p["success_fraction"] * self._travel

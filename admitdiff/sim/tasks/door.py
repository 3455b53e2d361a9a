"""Door opening (paper Sec. V-A, "Door Opening (pushing)"): press a lever handle down with the palm to unlatch,
then push the door open along +X.

Scene (all primitives, world frame, the table top at z = 0)::

    door_frame (fixed; origin on the hinge line at the door's front face, hinge side)
      └─ door (hinge joint ``door_hinge``, axis +z: a positive angle swings the free edge away from the robot, +x)
           panel box: thickness along x, width along −y from the hinge, standing 5 mm above the table
           └─ door_handle (hinge ``door_handle_joint``, axis −x = the door normal toward the robot:
                           a positive angle presses the lever's free end DOWN)
                stem capsule (door face -> pivot, along −x) + lever bar capsule (along +y, toward the hinge)

Latch: an equality constraint ``door_latch`` pins the door hinge at 0 while active. ``physics_hook`` (every
500 Hz physics step) deactivates it once the handle angle reaches ``unlatch_rad`` and re-activates it when
the door is closed again (hinge < ``relatch_rad``) with the handle released, as a spring latch does.

Handle spring: a preloaded torsion spring (``stiffness`` k, reference −``handle_preload_rad`` below the rest
stop at 0). The torque at angle θ is k (θ_0 + θ); at the palm's contact lever arm L (the palm's rear edge,
``palm_lever_arm_m`` from the pivot) the force needed is F(θ) = k (θ_0 + θ) / L. With the nominal values
(k = 1.6 N·m/rad, θ_0 = 0.375 rad, L = 0.04 m, unlatch at 0.25 rad) the palm feels 15 N when the lever starts
to move and 25 N at the unlatch angle; the randomized k in [1.4, 1.8] N·m/rad gives 21.9–28.1 N at unlatch,
the paper's 20–30 N.

The hand meets the lever with its palm facing down and its fingers along +y (yawed 90° from home), so the
fingers lie along the lever, parallel to the door, and the ring-finger side of the hand faces the door at
a clearance of about 1.5 cm (see ``docs/tasks.md``).

Visible state (``object_state``, 4): hinge-line position x, y (m, world; the door's pose), hinge angle (rad),
handle angle (rad). Hidden (never observed): the handle height error (the handle's true height differs from
the nominal ``handle_height_m`` by a few mm), the handle spring stiffness, the hinge friction and damping.
"""

from __future__ import annotations

import mujoco
import numpy as np
from numba import carray, cfunc, njit

from admitdiff.sim import kernels
from admitdiff.sim.tasks.base import Task, TaskConfig, register

# Fixed design values (conf/task/door.yaml ``params``): name -> (lower bound exclusive, meaning/unit)
_REQUIRED = {
    "door_width_m": "door panel width along y, m",
    "door_height_m": "door panel height, m",
    "door_thickness_m": "door panel thickness along x, m",
    "door_mass_kg": "door panel mass, kg",
    "handle_height_m": "nominal height of the lever axis above the table, m",
    "handle_standoff_m": "door face to lever axis, m",
    "handle_pivot_from_edge_m": "lever pivot distance from the door's free edge, m",
    "lever_length_m": "lever bar length from the pivot toward the hinge, m",
    "lever_radius_m": "lever bar radius, m",
    "handle_mass_kg": "handle mass, kg",
    "handle_preload_rad": "spring reference below the rest stop (preload), rad",
    "handle_max_rad": "handle travel to its lower stop, rad",
    "handle_damping_nms": "handle joint damping, N·m·s/rad",
    "unlatch_rad": "handle angle at which the latch releases, rad",
    "relatch_rad": "door angle below which a released handle re-latches, rad",
    "success_hinge_rad": "door angle for success, rad",
    "hinge_max_rad": "door opening limit, rad",
    "palm_lever_arm_m": "nominal pivot-to-palm-contact distance used to size the spring (docs), m",
}
_RANDOMIZED = ("door_x_m", "door_y_m", "hinge_damping_nms", "hinge_frictionloss_nm",
               "handle_height_error_m", "handle_stiffness_nm")


# ---- object_state layout (OBJECT_STATE_DIM,): the door as a camera sees it (indices into it) ----------------
HINGE_XY = slice(0, 2)   # m, world: the hinge line's x, y (door_frame's origin: front face, hinge side)
HINGE_ANGLE = 2          # rad, the door about its hinge: 0 closed, + swings the free edge away (+x)
HANDLE_ANGLE = 3         # rad, the lever about its stem: 0 at rest, + presses the free end down
OBJECT_STATE_DIM = 4


def check_params(cfg: TaskConfig, required: dict[str, str], randomized: tuple[str, ...]) -> dict[str, float]:
    """Validate a task's fixed params (all present, finite, > 0) and randomization names; return floats."""
    from admitdiff.sim.tasks.tools import check_task_params

    return check_task_params(cfg, required, randomized, positive=True)


def aim_global_camera(spec: mujoco.MjSpec, pos, target, fovy: float = 50.0) -> None:
    """Place the scene's global camera at ``pos`` looking at ``target`` (world, m), horizon level.

    The default global camera looks back at the robot from beyond the table, so a door or a cabinet standing
    in front of the robot would hide the hand and the handle; these tasks view the scene from the side.
    """
    pos, target = np.asarray(pos, float), np.asarray(target, float)
    f = target - pos
    f /= np.linalg.norm(f)
    x = np.cross(f, [0.0, 0.0, 1.0])
    if np.linalg.norm(x) < 1e-6:
        raise ValueError("aim_global_camera: the view direction must not be vertical")
    x /= np.linalg.norm(x)
    y = np.cross(-f, x)                       # camera y (up in the image); the camera looks along its −z
    cam = spec.camera("global_cam")
    cam.pos = list(pos)
    cam.alt.type = mujoco.mjtOrientation.mjORIENTATION_XYAXES
    cam.alt.xyaxes = list(np.concatenate([x, y]))
    cam.fovy = float(fovy)


def _id(model: mujoco.MjModel, objtype: mujoco.mjtObj, name: str) -> int:
    i = mujoco.mj_name2id(model, objtype, name)
    if i < 0:
        raise KeyError(f"{objtype.name} {name!r} not in the compiled model (was the task's build() run?)")
    return i


@register
class DoorTask(Task):
    """Press the lever handle down (20–30 N at the palm) to unlatch, then push the door open past 0.3 rad."""

    name = "door"
    object_state_dim = OBJECT_STATE_DIM   # layout: HINGE_XY, HINGE_ANGLE, HANDLE_ANGLE
    progress_index = HINGE_ANGLE

    def __init__(self, cfg: TaskConfig):
        super().__init__(cfg)
        self.p = check_params(cfg, _REQUIRED, _RANDOMIZED)
        p = self.p
        if p["unlatch_rad"] >= p["handle_max_rad"]:
            raise ValueError(f"door params: unlatch_rad ({p['unlatch_rad']}) must be below handle_max_rad "
                             f"({p['handle_max_rad']}), or the door can never unlatch")
        if p["success_hinge_rad"] >= p["hinge_max_rad"]:
            raise ValueError(f"door params: success_hinge_rad ({p['success_hinge_rad']}) must be below "
                             f"hinge_max_rad ({p['hinge_max_rad']})")
        if p["handle_pivot_from_edge_m"] + p["lever_length_m"] >= p["door_width_m"]:
            raise ValueError("door params: handle_pivot_from_edge_m + lever_length_m must be < door_width_m")

    # ------------------------------------------------------------------ nominal geometry (visible design)
    def nominal_frame_pos(self, door_x: float, door_y: float) -> np.ndarray:
        """Hinge-line origin (world, m) for a door whose front face is at x = door_x and centre at y = door_y."""
        return np.array([door_x, door_y + 0.5 * self.p["door_width_m"], 0.0])

    def handle_pivot_local(self) -> np.ndarray:
        """Nominal lever pivot in the door body frame (m): standoff toward the robot, near the free edge."""
        p = self.p
        return np.array([-p["handle_standoff_m"], -(p["door_width_m"] - p["handle_pivot_from_edge_m"]),
                         p["handle_height_m"]])

    # ------------------------------------------------------------------ scene
    def build(self, spec: mujoco.MjSpec) -> None:
        p = self.p
        G = mujoco.mjtGeom
        W, H, T = p["door_width_m"], p["door_height_m"], p["door_thickness_m"]
        mid = {k: 0.5 * (lo + hi) for k, (lo, hi) in self.cfg.randomization.items()}  # reset() moves it
        frame = spec.worldbody.add_body(name="door_frame", pos=list(self.nominal_frame_pos(mid["door_x_m"], mid["door_y_m"])))
        # jambs: visual only (the latch and the hinge limits do the mechanical work; fewer contacts)
        for nm, y in (("door_jamb_hinge", 0.012), ("door_jamb_free", -W - 0.012)):
            frame.add_geom(name=nm, type=G.mjGEOM_BOX, size=[0.02, 0.01, 0.5 * H + 0.02],
                           pos=[0.5 * T, y, 0.5 * H + 0.02], rgba=[0.35, 0.3, 0.25, 1.0],
                           contype=0, conaffinity=0, group=0)
        door = frame.add_body(name="door", pos=[0.0, 0.0, 0.0])
        door.add_joint(name="door_hinge", type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, 0, 1],
                       limited=mujoco.mjtLimited.mjLIMITED_TRUE, range=[0.0, p["hinge_max_rad"]],
                       damping=0.5, frictionloss=0.5, armature=0.01)
        door.add_geom(name="door_panel", type=G.mjGEOM_BOX, size=[0.5 * T, 0.5 * W, 0.5 * H],
                      pos=[0.5 * T, -0.5 * W, 0.5 * H + 0.005], mass=p["door_mass_kg"],
                      rgba=[0.75, 0.7, 0.6, 1.0], friction=[0.8, 0.005, 0.0001], group=0)
        handle = door.add_body(name="door_handle", pos=list(self.handle_pivot_local()))
        handle.add_joint(name="door_handle_joint", type=mujoco.mjtJoint.mjJNT_HINGE, axis=[-1, 0, 0],
                         limited=mujoco.mjtLimited.mjLIMITED_TRUE, range=[0.0, p["handle_max_rad"]],
                         stiffness=[1.6, 0.0, 0.0], springref=-p["handle_preload_rad"],
                         damping=p["handle_damping_nms"], armature=1e-4,
                         solref_limit=[0.004, 1.0])
        r, s, L = p["lever_radius_m"], p["handle_standoff_m"], p["lever_length_m"]
        m_stem = 0.3 * p["handle_mass_kg"]
        handle.add_geom(name="door_handle_stem", type=G.mjGEOM_CAPSULE, size=[0.8 * r, 0, 0],
                        fromto=[s - 0.001, 0, 0, 0, 0, 0], mass=m_stem, rgba=[0.7, 0.7, 0.72, 1.0], group=0)
        handle.add_geom(name="door_handle_lever", type=G.mjGEOM_CAPSULE, size=[r, 0, 0],
                        fromto=[0, 0, 0, 0, L, 0], mass=p["handle_mass_kg"] - m_stem,
                        rgba=[0.7, 0.7, 0.72, 1.0], friction=[1.0, 0.005, 0.0001], group=0)
        # side view (from −y, in front of the door): sees the palm on the lever and the door swing
        aim_global_camera(spec, pos=[0.40, -0.90, 0.42], target=[0.62, 0.02, 0.12], fovy=45.0)
        eq = spec.add_equality(name="door_latch", type=mujoco.mjtEq.mjEQ_JOINT, name1="door_hinge")
        eq.data = np.zeros(11)   # polycoef a0 = 0: hinge angle pinned at 0 rad while active
        eq.solref = [0.005, 1.0]

    def bind(self, sim) -> None:
        m = sim.model
        J = mujoco.mjtObj
        self.frame_body = _id(m, J.mjOBJ_BODY, "door_frame")
        self.handle_body = _id(m, J.mjOBJ_BODY, "door_handle")
        hinge = _id(m, J.mjOBJ_JOINT, "door_hinge")
        handle = _id(m, J.mjOBJ_JOINT, "door_handle_joint")
        self.hinge_jnt, self.handle_jnt = hinge, handle
        self.hinge_qadr, self.handle_qadr = int(m.jnt_qposadr[hinge]), int(m.jnt_qposadr[handle])
        self.hinge_dadr, self.handle_dadr = int(m.jnt_dofadr[hinge]), int(m.jnt_dofadr[handle])
        self.latch = _id(m, J.mjOBJ_EQUALITY, "door_latch")
        self.lever_geom = _id(m, J.mjOBJ_GEOM, "door_handle_lever")
        self.panel_geom = _id(m, J.mjOBJ_GEOM, "door_panel")
        # the scene compiles angles in radians; a degree compiler would silently scale the handle's travel
        if not np.isclose(m.jnt_range[handle, 1], self.p["handle_max_rad"]):
            raise RuntimeError(f"door handle range compiled to {m.jnt_range[handle]} (expected radians)")
        self._unlatch = self.p["unlatch_rad"]
        self._relatch = self.p["relatch_rad"]

    # ------------------------------------------------------------------ episode
    def reset(self, sim, rng: np.random.Generator) -> dict[str, float]:
        m, d = sim.model, sim.data
        params = self.cfg.sample(rng)
        m.body_pos[self.frame_body] = self.nominal_frame_pos(params["door_x_m"], params["door_y_m"])
        pivot = self.handle_pivot_local()
        pivot[2] += params["handle_height_error_m"]           # hidden kinematic error
        m.body_pos[self.handle_body] = pivot
        m.jnt_stiffness[self.handle_jnt] = params["handle_stiffness_nm"]     # hidden
        m.qpos_spring[self.handle_qadr] = -self.p["handle_preload_rad"]
        m.dof_damping[self.hinge_dadr] = params["hinge_damping_nms"]          # hidden
        m.dof_frictionloss[self.hinge_dadr] = params["hinge_frictionloss_nm"]  # hidden
        d.qpos[self.hinge_qadr] = 0.0
        d.qpos[self.handle_qadr] = 0.0
        d.qvel[self.hinge_dadr] = 0.0
        d.qvel[self.handle_dadr] = 0.0
        d.eq_active[self.latch] = 1
        mujoco.mj_forward(m, d)
        sim.robot.reset()
        return params

    def physics_hook(self, sim) -> None:
        _latch(sim.data.qpos, sim.data.eq_active.view(np.uint8), self._gate_state())

    def physics_gate(self, sim):
        """The whole hook is compiled (:func:`_latch`): no Python part."""
        return _LATCH_GATE, self._gate_state()

    def _gate_state(self) -> np.ndarray:
        """[latch equality id, handle qpos adr, hinge qpos adr, unlatch rad, relatch rad] for :func:`_latch`."""
        st = getattr(self, "_latch_st", None)
        if st is None:
            st = self._latch_st = np.array([self.latch, self.handle_qadr, self.hinge_qadr, self._unlatch,
                                            self._relatch], np.float64)
        return st

    def object_state(self, sim) -> np.ndarray:
        s = np.empty(OBJECT_STATE_DIM)
        s[HINGE_XY] = sim.model.body_pos[self.frame_body][:2]
        s[HINGE_ANGLE] = sim.data.qpos[self.hinge_qadr]
        s[HANDLE_ANGLE] = sim.data.qpos[self.handle_qadr]
        return s

    # ------------------------------------------------------------------ predicates
    def hinge_angle(self, sim) -> float:
        return float(sim.data.qpos[self.hinge_qadr])

    def handle_angle(self, sim) -> float:
        return float(sim.data.qpos[self.handle_qadr])

    def latched(self, sim) -> bool:
        return bool(sim.data.eq_active[self.latch])

    def success(self, sim) -> bool:
        return self.hinge_angle(sim) >= self.p["success_hinge_rad"]


@njit(cache=True)
def _latch(qpos, eq_active, st):
    """The spring latch (module docstring) after one physics step; ``st`` of ``Door._gate_state``. Returns 0:
    the hook has no Python part."""
    latch, handle, hinge = int(st[0]), int(st[1]), int(st[2])
    if eq_active[latch]:
        if qpos[handle] >= st[3]:
            eq_active[latch] = 0
    elif qpos[hinge] < st[4] and qpos[handle] < st[3]:
        eq_active[latch] = 1
    return 0


@cfunc(kernels.GATE_SIG, cache=True)
def _latch_c(st, n_st, qpos, nq, sensordata, nsensor, eq_active, neq, xpos, xmat, nbody):
    return _latch(carray(qpos, nq), carray(eq_active, neq), carray(st, n_st))


_LATCH_GATE = kernels.gate_function(_latch_c)

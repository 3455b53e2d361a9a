"""Hand-held tools shared by the grasping tasks (insertion, wipe, draw): the "spool" grip, the side grasp
that cages it, fixtures (docks, boards with a hole), marks laid on a surface, and config checks.

Why a spool, and why the hand is rolled (measured in this scene; ``docs/tasks.md`` "Grasping" has the numbers)
    Fingertip pinches do not hold task forces (``shared/design/leap-hand-notes.md``). The curled-finger cage of
    the notes (index, middle and ring at mcp 1.0, rot 0, pip 1.3, dip 1.7 rad, thumb open) encloses a cylinder
    of radius 9 mm along the palm y axis, but loosely: the cylinder rattles ~2 cm between the palm and the
    "bowl" of the middle and distal phalanges, and along its axis it is held by friction only. Under the
    finger servos' 0.5 N·m limit, tightening the targets (the notes' +0.15 rad) made the fingers snap over the
    shaft or flip the pip joints here; friction alone dropped the tool under its own weight.
    The spool fixes the axis geometrically: a shaft (capsule, radius 9 mm) with a collar above the index finger
    and a collar (or the tool's body) below the ring finger. With the hand ROLLED so that the palm y axis points
    down, the tool hangs on the upper collar and a task force that pushes the tool up (pressing a marker, an
    eraser or a plug onto a surface) is taken by the lower collar against the ring finger: the fingers carry
    it with their servos instead of friction. Across the shaft the cage holds by geometry, with up to ~1.5 cm of
    clearance (the tool settles somewhere in it): the demonstrators therefore aim the tool's visible pose, not
    the hand's.

Grasp frame (``GRASP_QUAT``, hand yaw 0): fingers along world −y, palm normal (EE +z) along world +x, palm y
axis (index → ring) along world −z, the thumb pointing up. The tool stands in front of the palm. A hand yaw ψ
rotates this about world z (``grasp_quat``).

Tool frame (every tool): origin on the tool axis at the top face of the lower collar (the "grip datum"),
z up the axis. The shaft runs from z = 0 to ``GRIP_LENGTH``; the business end (pad, prong, felt tip) is below
z = 0. When grasped, the datum sits at ``DATUM_IN_EE`` in the EE (``ft_site``) frame.

Contact settings: the grip (shaft, collars) has friction 1.0 (a rubberised grip), condim 4 (torsional friction
stops the tool spinning about a contact normal) and ``GRIP_SOLREF``, with geom priority 1 so these values, not a
mix with the fingers', govern grip contacts. Working ends (felt tip, felt pad, prong) also take priority 1 and
their own, softer ``FELT_SOLREF``/``HARD_END_SOLREF`` (see below) and their task's (hidden) friction.
Collision primitives only: capsules and boxes (analytic colliders); the collars are square plates that only
touch a finger when the tool is loaded along its axis.
"""

from __future__ import annotations

import math
from typing import Any

import mujoco
import numpy as np

from admitdiff import keys
from admitdiff.geometry_np import (  # noqa: F401  (re-exported: the tasks', demonstrators' and tests' tools.xxx)
    lowpass_alpha, quat_mul, rot_z, wrap_pi, yaw_of, yaw_quat)
from admitdiff.sim.tasks.base import TaskConfig

G = mujoco.mjtGeom


# ---- the grasp ---------------------------------------------------------------------------------------------
# EE axes in world at hand yaw 0 (columns): x = (0, −1, 0) fingers, y = (0, 0, −1) index→ring, z = (1, 0, 0) palm.
GRASP_R = np.array([[0.0, 0.0, 1.0],
                    [-1.0, 0.0, 0.0],
                    [0.0, -1.0, 0.0]])
GRASP_QUAT = np.array([0.5, -0.5, 0.5, -0.5])     # (w, x, y, z) of GRASP_R
# Grip datum in the EE frame: the cage's centre line at (x 40 mm, z 62 mm) (the finger bowl of the notes
# posture, 15 mm off the palm face), and the lower collar's top face 4 mm below the ring finger's lower edge.
DATUM_IN_EE = np.array([0.040, 0.077, 0.062])      # m
SHAFT_RADIUS = 0.009                               # m, what the curled fingers enclose (notes: <= 9 mm)
GRIP_LENGTH = 0.131                                # m, lower collar top to upper collar bottom (index + 4 mm)
COLLAR_HALF_SIDE = 0.013                           # m, square collar plates: wider than the cage's opening and,
                                                   # unlike discs (cylinder-box contacts chatter), analytic box-box
COLLAR_HALF = 0.004                                # m, half thickness
CAGE_JOINTS = (1.0, 0.0, 1.3, 1.7)                 # rad, mcp rot pip dip of index, middle, ring (the notes)
_IF, _MF, _RF = slice(0, 4), slice(4, 8), slice(8, 12)
OPEN_HAND = np.zeros(keys.FINGER_DIM)
CAGE = np.zeros(keys.FINGER_DIM)
CAGE[_IF] = CAGE[_MF] = CAGE[_RF] = CAGE_JOINTS    # thumb stays at zero (open, pointing up)
TOOL_FRICTION = (1.0, 0.005, 0.0001)
TOOL_CONDIM = 4
# Working ends that touch a surface (felt tip, felt pad, prong) take their contact parameters alone (geom priority 1)
# and are softer than the hand: the tool sits between a stiff surface and the stiff finger that carries its
# collar, and with two stiff contacts around a 40 g body the solver alternates between ~0.6 N and ~16 N from one
# 2 ms step to the next (measured on the marker's touch sensor). A felt tip is soft anyway.
FELT_SOLREF = (0.02, 1.0)
HARD_END_SOLREF = (0.01, 1.0)
# The grip (shaft, collars) against the fingers: a 10 ms time constant (priority 1, so the fingers' 4 ms is not
# mixed in). A loosely caged tool dragged across a surface rattles between the fingers; with 4 ms contacts the
# rattle hammered the marker's tip with 15-50 N spikes lasting one 2 ms step; 10 ms halves them. The shaft then
# sinks ~0.5 mm into a finger under its servo's 0.5 N·m, which the cage's clearance absorbs.
GRIP_SOLREF = (0.01, 1.0)
VISUAL = dict(contype=0, conaffinity=0, group=0)   # seen by the cameras, never in contact


def grasp_quat(hand_yaw: float = 0.0) -> np.ndarray:
    """EE orientation (w, x, y, z) of the side grasp, yawed by ``hand_yaw`` rad about world z."""
    return quat_mul(yaw_quat(hand_yaw), GRASP_QUAT)


def datum_offset(hand_yaw: float = 0.0) -> np.ndarray:
    """(3,) m, world: grip datum minus EE position when the tool is caged, at hand yaw ``hand_yaw``."""
    return rot_z(hand_yaw) @ (GRASP_R @ DATUM_IN_EE)


def grasp_ee_pos(datum_world: np.ndarray, hand_yaw: float = 0.0) -> np.ndarray:
    """EE position (m, world) that puts the cage on a tool whose grip datum is at ``datum_world``."""
    return np.asarray(datum_world, float) - datum_offset(hand_yaw)


# ---- scene builders ----------------------------------------------------------------------------------------
def add_spool(body: mujoco.MjsBody, prefix: str, mass_kg: float, rgba=(0.2, 0.45, 0.85, 1.0),
              collar_rgba=(0.95, 0.55, 0.1, 1.0), lower_collar: bool = True) -> None:
    """The grip: shaft capsule from the datum up ``GRIP_LENGTH``, an upper collar above it and (unless the tool's
    body serves as one) a lower collar below the datum. ``mass_kg`` is split 70/15/15 over shaft and collars."""
    common = dict(friction=list(TOOL_FRICTION), condim=TOOL_CONDIM, solref=list(GRIP_SOLREF), priority=1, group=0)
    body.add_geom(name=f"{prefix}_shaft", type=G.mjGEOM_CAPSULE, size=[SHAFT_RADIUS, 0.5 * GRIP_LENGTH, 0],
                  pos=[0, 0, 0.5 * GRIP_LENGTH], mass=0.7 * mass_kg, rgba=list(rgba), **common)
    half = [COLLAR_HALF_SIDE, COLLAR_HALF_SIDE, COLLAR_HALF]
    body.add_geom(name=f"{prefix}_collar_top", type=G.mjGEOM_BOX, size=half,
                  pos=[0, 0, GRIP_LENGTH + COLLAR_HALF], mass=0.15 * mass_kg, rgba=list(collar_rgba), **common)
    if lower_collar:
        body.add_geom(name=f"{prefix}_collar_bottom", type=G.mjGEOM_BOX, size=half,
                      pos=[0, 0, -COLLAR_HALF], mass=0.15 * mass_kg, rgba=list(collar_rgba), **common)


def add_square_hole(body: mujoco.MjsBody, prefix: str, outer_half: float, hole_half: float, height: float,
                    floor: float, rgba, friction=(0.6, 0.005, 0.0001), low_sides_m: float = 0.0, **kw) -> None:
    """A block of ``2 outer_half`` square and ``height`` with a square hole of ``2 hole_half`` (a dock, a socket):
    four wall boxes around the hole and a floor of thickness ``floor`` under it. Body frame: the top face centre
    of the hole. The walls extend from z = −height to 0; with ``low_sides_m`` > 0 the two walls along x stop that
    much lower, so a plate resting on the block touches two walls, not four (8 contacts instead of 16: speed)."""
    if not 0 < hole_half < outer_half:
        raise ValueError(f"add_square_hole({prefix}): need 0 < hole_half ({hole_half}) < outer_half ({outer_half})")
    if not 0 <= low_sides_m < height - floor:
        raise ValueError(f"add_square_hole({prefix}): low_sides_m must be in [0, height - floor), got {low_sides_m}")
    w = 0.5 * (outer_half - hole_half)       # wall half thickness
    c = hole_half + w                        # wall centre distance from the hole axis
    hz = 0.5 * height
    hl = 0.5 * (height - low_sides_m)
    walls = (("xp", [c, 0, -hz], [w, outer_half, hz]), ("xn", [-c, 0, -hz], [w, outer_half, hz]),
             ("yp", [0, c, -height + hl], [hole_half, w, hl]), ("yn", [0, -c, -height + hl], [hole_half, w, hl]))
    for nm, pos, size in walls:
        body.add_geom(name=f"{prefix}_wall_{nm}", type=G.mjGEOM_BOX, size=size, pos=pos, rgba=list(rgba),
                      friction=list(friction), **kw)
    body.add_geom(name=f"{prefix}_floor", type=G.mjGEOM_BOX, size=[hole_half, hole_half, 0.5 * floor],
                  pos=[0, 0, -height + 0.5 * floor], rgba=list(rgba), friction=list(friction), **kw)


def add_marks(body: mujoco.MjsBody, prefix: str, points: np.ndarray, half: float, z: float, rgba) -> list[str]:
    """Visual-only square marks (ink cells, path dots) of side ``2 half`` at ``points`` (N, 2) on a surface at
    height ``z`` of ``body``. Squares, not discs: MuJoCo draws a cylinder as a many-sliced mesh; with its 40 path
    dots as discs the drawing scene's two cameras rendered 81 frames/s in the collection bench, as squares 157
    (docs/bench/issue19/bench_collect50*.json); at 96 px a 5 mm disc and a 5 mm square are the same few pixels."""
    names = []
    for i, (x, y) in enumerate(np.asarray(points, float)):
        nm = f"{prefix}_{i}"
        body.add_geom(name=nm, type=G.mjGEOM_BOX, size=[half, half, 0.0004], pos=[x, y, z], rgba=list(rgba), **VISUAL)
        names.append(nm)
    return names


def set_free_pose(model: mujoco.MjModel, data: mujoco.MjData, body: int, pos, quat) -> None:
    """Put a free body at (pos, quat) with zero velocity (reset time only)."""
    j = model.body_jntadr[body]
    if j < 0 or model.jnt_type[j] != mujoco.mjtJoint.mjJNT_FREE:
        raise ValueError(f"body {body} has no free joint")
    qa, da = model.jnt_qposadr[j], model.jnt_dofadr[j]
    data.qpos[qa:qa + 3] = pos
    data.qpos[qa + 3:qa + 7] = quat
    data.qvel[da:da + 6] = 0.0


def sensor_adr(model: mujoco.MjModel, name: str) -> int:
    i = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SENSOR, name)
    if i < 0:
        raise KeyError(f"sensor {name!r} not in the compiled model (was the task's build() run?)")
    return int(model.sensor_adr[i])


def contact_force_between(model: mujoco.MjModel, data: mujoco.MjData, body_a: int, geoms_b: set[int]) -> float:
    """Sum of normal contact forces (N) between geoms of ``body_a`` and any geom in ``geoms_b``."""
    total, f = 0.0, np.zeros(6)
    gb = model.geom_bodyid
    for i in range(data.ncon):
        c = data.contact[i]
        g1, g2 = c.geom1, c.geom2
        if (gb[g1] == body_a and g2 in geoms_b) or (gb[g2] == body_a and g1 in geoms_b):
            mujoco.mj_contactForce(model, data, i, f)
            total += f[0]
    return total


# ---- config checks -----------------------------------------------------------------------------------------
def check_task_params(cfg: TaskConfig, required: dict[str, str], randomized: tuple[str, ...],
                      positive: bool = True) -> dict[str, Any]:
    """Validate a task's ``params`` (all present; numbers finite and, if ``positive``, > 0) and the names of its
    ``randomization`` (all present, none unknown). Returns the params (numbers as float)."""
    missing = [k for k in required if k not in cfg.params]
    if missing:
        raise ValueError(f"conf/task/{cfg.name}.yaml params: missing {missing}; expected "
                         + "; ".join(f"{k} ({v})" for k, v in required.items()))
    unknown_p = sorted(set(cfg.params) - set(required))
    if unknown_p:
        raise ValueError(f"conf/task/{cfg.name}.yaml params: unknown {unknown_p}; known {list(required)}")
    out: dict[str, Any] = {}
    for k in required:
        v = cfg.params[k]
        if isinstance(v, str):
            out[k] = v
            continue
        if isinstance(v, (list, tuple)):
            arr = [float(x) for x in v]
            if not all(math.isfinite(x) and (x > 0 or not positive) for x in arr):
                raise ValueError(f"conf/task/{cfg.name}.yaml params.{k} must be finite{' and > 0' if positive else ''} "
                                 f"({required[k]}), got {v!r}")
            out[k] = arr
            continue
        x = float(v)
        if not math.isfinite(x) or (positive and x <= 0):
            raise ValueError(f"conf/task/{cfg.name}.yaml params.{k} must be finite{' and > 0' if positive else ''} "
                             f"({required[k]}), got {v!r}")
        out[k] = x
    missing_r = [k for k in randomized if k not in cfg.randomization]
    if missing_r:
        raise ValueError(f"conf/task/{cfg.name}.yaml randomization: missing {missing_r}; expected {list(randomized)}")
    unknown = sorted(set(cfg.randomization) - set(randomized))
    if unknown:
        raise ValueError(f"conf/task/{cfg.name}.yaml randomization: unknown {unknown}; known {list(randomized)}")
    return out


def body_id(model: mujoco.MjModel, name: str) -> int:
    i = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)
    if i < 0:
        raise KeyError(f"body {name!r} not in the compiled model (was the task's build() run?)")
    return i


def geom_id(model: mujoco.MjModel, name: str) -> int:
    i = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)
    if i < 0:
        raise KeyError(f"geom {name!r} not in the compiled model (was the task's build() run?)")
    return i

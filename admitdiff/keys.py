"""TensorDict keys, action/observation layouts, and the glossary of axis letters.

One constant per key and per layout slice: code names keys and slices through these constants (the per-task
``object_state`` layouts live with their tasks, ``sim/tasks/<task>.py``).

Axis letters used in shape comments across the package
    B   batch (environments or training windows)
    To  observation horizon (2 in the paper)
    Tp  prediction horizon (16)
    Ta  action horizon, the steps executed out of Tp (8)
    D   feature / action dimension
    C, H, W   image channels, height, width (uint8 (C, H, W) in storage)

Conventions (written once here, referenced everywhere else)
    Units       SI: m, rad, s, N, N*m, kg.
    Rates       physics + control 500 Hz (dt 0.002 s); policy + images 10 Hz; chunk points 0.1 s apart.
    World frame z-up, robot base at the origin.
    EE frame    the F/T sensor site on the wrist (``ft_site``).
    Rotation6d  Zhou et al. 2019: the first two COLUMNS of the rotation matrix, concatenated,
                ``r6 = [R[:, 0], R[:, 1]]`` (see admitdiff.geometry).
    Quaternion  scalar-first (w, x, y, z), as MuJoCo.
    FORCE SIGN  F is the force exerted BY the environment ON the hand, measured at the F/T site,
                with the hand's own weight removed. Pressing the palm down on a table reads F_z > 0
                in the world frame. The admittance law, the dataset's force label, the observation
                and every plot use this sign. The controller sees F in the WORLD frame.
"""

from __future__ import annotations

# ---- observation keys (per policy step) -------------------------------------------------------
IMAGE_GLOBAL = "image_global"      # uint8 (C, H, W), fixed global camera
IMAGE_PALM = "image_palm"          # uint8 (C, H, W), camera in the palm
EE_POS = "ee_pos"                  # (3,) m, world frame, F/T site position
EE_ROT6D = "ee_rot6d"              # (6,) rotation6d of the F/T site, world frame
FINGERS = "fingers"                # (16,) rad, LEAP joint positions in FINGER_JOINTS order
WRENCH = "wrench"                  # (6,) [force N | torque N*m], world frame, low-pass filtered
WRENCH_EE = "wrench_ee"            # (6,) same, expressed in the EE (sensor) frame
OBJECT_STATE = "object_state"      # (task-dependent,) optional low-dim object state
ACTION = "action"                  # (28,) or chunk (Ta, 28), see ACTION_SLICES

CAMERAS = ("global", "palm")
CAMERA_KEYS = {"global": IMAGE_GLOBAL, "palm": IMAGE_PALM}

# ---- action layout: [position 3 | rotation6d 6 | fingers 16 | force 3] = 28 -------------------
POS_DIM, ROT6D_DIM, FINGER_DIM, FORCE_DIM = 3, 6, 16, 3
ACTION_POS = slice(0, 3)           # desired EE position p_d, m, world
ACTION_ROT6D = slice(3, 9)         # desired EE rotation, rotation6d, world
ACTION_FINGERS = slice(9, 25)      # finger joint targets, rad
ACTION_FORCE = slice(25, 28)       # desired contact force F_d, N, world, FORCE SIGN above
ACTION_POSE = slice(0, 9)          # position + rotation6d (the pose head)
ACTION_DIM = 28
ACTION_DIM_NO_FORCE = 25           # baselines (DP, CP) predict no force
ACTION_SLICES = {
    "pos": ACTION_POS,
    "rot6d": ACTION_ROT6D,
    "fingers": ACTION_FINGERS,
    "force": ACTION_FORCE,
}

# ---- per-step traces from the chunk-execution transform (500 Hz, per env step) ----------------
TRACE_FORCE = "trace_force"            # (n_sub, 3) measured F, world, N
TRACE_FORCE_DESIRED = "trace_force_d"  # (n_sub, 3) interpolated F_d, world, N
TRACE_POS_CMD = "trace_pos_cmd"        # (n_sub, 3) commanded position (after admittance), m
TRACE_POS_DESIRED = "trace_pos_d"      # (n_sub, 3) interpolated p_d, m
TRACE_POS = "trace_pos"                # (n_sub, 3) actual EE position, m
TRACE_LIMITS = "trace_limits"          # (4,) int64: substeps each safety limit acted, in LIMIT_NAMES order
LIMIT_NAMES = ("deviation_clamped", "speed_clamped", "force_limited", "workspace_clamped")

# ---- episode / store metadata -------------------------------------------------------------------
EPISODE = "episode"                # int64 episode id per step
STEP = "step"                      # int64 step index inside the episode
DONE = "done"
SUCCESS = "success"
PAD_MASK = "pad_mask"              # bool (B, T): True where a window step is real, False where padded

# ---- robot ----------------------------------------------------------------------------------------
ARM_JOINTS = (
    "shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint",
    "wrist_1_joint", "wrist_2_joint", "wrist_3_joint",
)
# LEAP Hand joints, mapped by NAME (the model's own names); the action's finger slice uses this order.
FINGER_JOINTS = (
    "if_mcp", "if_rot", "if_pip", "if_dip",
    "mf_mcp", "mf_rot", "mf_pip", "mf_dip",
    "rf_mcp", "rf_rot", "rf_pip", "rf_dip",
    "th_cmc", "th_axl", "th_mcp", "th_ipl",
)
FINGERTIPS = ("if", "mf", "rf", "th")   # fingertip sites are named f"{tip}_tip_site"

TASKS = ("insertion", "door", "drawer", "wipe", "draw")
# robosuite 1.5's own Door and Wipe with its UR5e (envs/robosuite_env.py): outside benchmarks, low-dimensional
# observations only. Results, runs and experiment YAMLs name them by task_slug (no ":" in file names).
ROBOSUITE_TASKS = ("robosuite:door", "robosuite:wipe")
ALL_TASKS = TASKS + ROBOSUITE_TASKS


def task_slug(task: str) -> str:
    """The task's name in file and folder names: ``robosuite:wipe`` -> ``robosuite_wipe``; ours unchanged."""
    return task.replace(":", "_")


def is_robosuite(task: str) -> bool:
    return task in ROBOSUITE_TASKS


# how an evaluation episode ended (the episodes.csv ``outcome`` column): success; the time limit; or the task's
# own unrecoverable failure (draw: the marker's tip broke; insertion: the plug jammed; robosuite:wipe: robosuite's
# early termination, an arm-table collision or a joint limit)
OUTCOMES = ("success", "time-out", "broken tip", "jam", "early termination")

# ---- rates ------------------------------------------------------------------------------------------
PHYSICS_DT = 0.002                 # s, 500 Hz physics and control
POLICY_DT = 0.1                    # s, 10 Hz policy, images and chunk point spacing
SUBSTEPS = round(POLICY_DT / PHYSICS_DT)  # 50 physics steps per policy step

# Wiping (paper Sec. V-A "Wiping (rubbing)"): grasp a randomly placed eraser with three fingers, move to the marked
# area of a whiteboard and wipe it, pressing along Z while moving along X. PROPOSED values (gains from the paper;
# ranges and limits to be confirmed by whoever implements admitdiff/sim/tasks/wipe.py). Units SI.
name: wipe
episode_seconds: 20.0          # s
cameras: [global, palm]        # paper: global + palm-mounted camera
image_size: 96
admittance:                    # paper: M_d = 5, B_d = 300, K_d = 2000
  mass: 5.0
  damping: 300.0
  stiffness: 2000.0
  max_deviation_m: 0.03
  max_speed_m_s: 0.3
  force_limit_n: 40.0
randomization:
  eraser_x_m: [0.40, 0.50]               # visible: eraser position on the table, world
  eraser_y_m: [-0.10, 0.10]
  eraser_yaw_rad: [-0.4, 0.4]            # visible
  mark_x_m: [0.55, 0.62]                 # visible: centre of the marked area on the board
  mark_y_m: [-0.08, 0.08]
  board_height_error_m: [-0.005, 0.005]  # hidden: board surface height minus the nominal one
  board_friction: [0.3, 0.6]             # hidden: eraser-board friction coefficient
  board_timeconst_s: [0.004, 0.01]       # hidden: board contact stiffness (geom_solref time constant)
params:
  wipe_force_n: 10.0                     # nominal pressing force
  mark_size_m: [0.08, 0.05]              # marked area (x, y)
  erased_fraction: 0.9                   # success: this fraction of the ink cells erased

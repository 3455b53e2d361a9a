# Wiping (paper Sec. V-A "Wiping (rubbing)"): grasp a randomly placed eraser with three fingers, move to the marked
# area of a whiteboard and wipe it, pressing along Z while moving along X. Task: admitdiff/sim/tasks/wipe.py;
# demonstrator: admitdiff/demos/wipe.py; the grip: admitdiff/sim/tasks/tools.py. Units SI (m, rad, s, N, kg).
# Ranges are uniform [low, high]; docs/tasks.md explains each one.
name: wipe
episode_seconds: 35.0          # s; the scripted demonstration takes 18-30 s (1-3 push strokes)
cameras: [global, palm]        # paper: global + palm-mounted camera
image_size: 96
admittance:                    # AdmittanceConfig fields (paper: M_d = 5, B_d = 300, K_d = 2000)
  mass: 5.0                    # kg
  damping: 300.0               # N s/m
  stiffness: 2000.0            # N/m
  max_deviation_m: 0.03        # |p - p_d| clamp, m
  max_speed_m_s: 0.3           # m/s
  force_limit_n: 40.0          # N
randomization:
  eraser_x_m: [0.40, 0.47]               # visible: eraser grip position on the table, world
  eraser_y_m: [0.17, 0.23]
  eraser_yaw_rad: [-0.3, 0.3]            # visible: pad heading
  board_x_m: [0.53, 0.57]                # visible: whiteboard centre, world
  board_y_m: [-0.10, -0.06]
  mark_dx_m: [-0.03, 0.03]               # visible: marked-area centre relative to the board centre
  mark_dy_m: [-0.04, 0.04]
  board_height_error_m: [-0.005, 0.005]  # hidden: board surface height minus the nominal one
  board_friction: [0.3, 0.6]             # hidden: pad-board friction coefficient
  board_timeconst_s: [0.01, 0.03]        # hidden: felt pad-board contact stiffness (geom_solref time constant), s
params:
  board_size_m: [0.24, 0.30]             # whiteboard (x, y)
  board_thickness_m: 0.02
  board_height_m: 0.02                   # nominal top height (the board lies on the table)
  mark_size_m: [0.08, 0.05]              # marked area (x, y)
  mark_cell_m: 0.01                      # ink cell pitch: 8 x 5 = 40 cells
  pad_size_m: [0.06, 0.05, 0.024]        # felt pad (x, y, z)
  eraser_mass_kg: 0.06
  erase_force_n: 4.0                     # a quadrant erases under 1/4 of this (the pad pressing flat with 4 N)
  erased_fraction: 0.9                   # success: this fraction of the ink cells erased
  wipe_force_n: 8.0                      # nominal pressing force of the demonstrator

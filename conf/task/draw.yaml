# Drawing (paper Sec. V-A "Drawing (scratching)"): grasp a marker and draw a trajectory on a board while keeping a
# consistent force along Z. PROPOSED values (gains from the paper; ranges and limits to be confirmed by whoever
# implements admitdiff/sim/tasks/draw.py). Units SI.
name: draw
episode_seconds: 20.0          # s
cameras: [global, palm]        # paper: global + palm-mounted camera
image_size: 96
admittance:                    # paper: M_d = 3, B_d = 270, K_d = 1540
  mass: 3.0
  damping: 270.0
  stiffness: 1540.0
  max_deviation_m: 0.02
  max_speed_m_s: 0.25
  force_limit_n: 20.0
randomization:
  marker_x_m: [0.40, 0.50]               # visible: marker position on the table, world
  marker_y_m: [-0.10, 0.10]
  marker_yaw_rad: [-0.4, 0.4]            # visible
  board_x_m: [0.55, 0.62]                # visible: board (paper) centre
  board_y_m: [-0.06, 0.06]
  board_height_error_m: [-0.004, 0.004]  # hidden: paper surface height minus the nominal one
  board_friction: [0.2, 0.5]             # hidden: marker-tip friction coefficient
params:
  draw_force_n: 3.0                      # nominal tip force
  trajectory: square                     # shape to trace
  trajectory_size_m: 0.06
  coverage_tolerance_m: 0.005            # success: ink within this distance of the trajectory ...
  coverage_fraction: 0.8                 # ... along this fraction of its length

# Drawing (paper Sec. V-A "Drawing (scratching)"): grasp a marker and draw a trajectory on a board while keeping a
# consistent force along Z. Task: admitdiff/sim/tasks/draw.py; demonstrator: admitdiff/demos/draw.py; the grip:
# admitdiff/sim/tasks/tools.py. Units SI. Ranges are uniform [low, high]; docs/tasks.md explains each one.
name: draw
episode_seconds: 30.0          # s; the scripted demonstration takes 17-24 s
cameras: [global, palm]        # paper: global + palm-mounted camera
image_size: 96
admittance:                    # AdmittanceConfig fields (paper: M_d = 3, B_d = 270, K_d = 1540)
  mass: 3.0                    # kg
  damping: 270.0               # N s/m
  stiffness: 1540.0            # N/m
  max_deviation_m: 0.02        # m
  max_speed_m_s: 0.25          # m/s
  force_limit_n: 20.0          # N
randomization:
  marker_x_m: [0.40, 0.47]               # visible: marker holder position on the table, world
  marker_y_m: [0.17, 0.23]
  board_x_m: [0.53, 0.57]                # visible: whiteboard centre, world
  board_y_m: [-0.10, -0.06]
  path_dx_m: [-0.03, 0.03]               # visible: path centre relative to the board centre
  path_dy_m: [-0.03, 0.03]
  path_yaw_rad: [-3.1416, 3.1416]        # visible: path heading
  path_size_m: [0.05, 0.07]              # visible: path size across
  path_shape: [0.0, 5.0]                 # visible: floor() indexes (line, arc, V, L, Z)
  board_height_error_m: [-0.004, 0.004]  # hidden: board surface height minus the nominal one
  board_friction: [0.15, 0.3]            # hidden: tip-board friction coefficient (felt on a whiteboard)
params:
  board_size_m: [0.24, 0.30]             # whiteboard (x, y)
  board_thickness_m: 0.02
  board_height_m: 0.02                   # nominal top height (the board lies on the table)
  tip_radius_m: 0.004                    # felt tip (capsule)
  tip_length_m: 0.018                    # below the lower collar
  holder_half_m: 0.02
  holder_hole_half_m: 0.008
  holder_height_m: 0.03                  # the tip hangs in the hole, the lower collar rests on the rim
  marker_mass_kg: 0.04
  path_points: 40                        # ink dots along the path (1.3-2.7 mm apart)
  ink_radius_m: 0.003                    # a dot is inked when the tip passes within 3 mm
  ink_force_min_n: 1.0                   # ink band: the felt lays ink between 1 N ...
  ink_force_max_n: 6.0                   # ... and 6 N
  break_force_n: 12.0                    # failure: the felt tip breaks above 12 N
  inked_fraction: 0.8                    # success: 80 % of the dots inked
  draw_force_n: 3.0                      # nominal tip force of the demonstrator

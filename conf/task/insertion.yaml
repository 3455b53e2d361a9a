# Insertion (paper Sec. V-A "Insertion (grasping and twisting)"): grasp a randomly placed charger plug, stabilise it
# with three fingers, align it with a 2 cm hole and insert it, correcting misalignment by rotating the plug and
# adjusting force along X and Y. PROPOSED values (gains from the paper; ranges and limits to be confirmed by
# whoever implements admitdiff/sim/tasks/insertion.py). Units SI; ranges uniform [low, high].
name: insertion
episode_seconds: 20.0          # s
cameras: [global, palm]        # paper: global + palm-mounted camera
image_size: 96
admittance:                    # paper: M_d = 3, B_d = 270, K_d = 1540
  mass: 3.0
  damping: 270.0
  stiffness: 1540.0
  max_deviation_m: 0.02
  max_speed_m_s: 0.25
  force_limit_n: 25.0
randomization:
  plug_x_m: [0.42, 0.52]                 # visible: plug position on the table, world
  plug_y_m: [-0.08, 0.08]
  plug_yaw_rad: [-0.5, 0.5]              # visible
  hole_x_m: [0.55, 0.62]                 # visible: socket position
  hole_y_m: [-0.10, 0.10]
  hole_offset_x_m: [-0.004, 0.004]       # hidden: true hole centre minus the marked one
  hole_offset_y_m: [-0.004, 0.004]       # hidden
  socket_height_error_m: [-0.003, 0.003] # hidden
  plug_friction: [0.4, 0.8]              # hidden: plug-socket friction coefficient
params:
  hole_diameter_m: 0.02
  plug_radius_m: 0.0085                  # cageable by the curled LEAP fingers (leap-hand-notes: <= 9 mm)
  insertion_depth_m: 0.015               # success: plug tip this deep in the hole

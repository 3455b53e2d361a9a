# Insertion (paper Sec. V-A "Insertion (grasping and twisting)"): grasp a randomly placed charger plug, stabilise it
# with three fingers, align it with a 2 cm hole marked with blue tape and insert it, correcting misalignment by
# rotating the plug and adjusting force along X and Y. Task: admitdiff/sim/tasks/insertion.py; demonstrator:
# admitdiff/demos/insertion.py; the grip: admitdiff/sim/tasks/tools.py. Units SI; ranges uniform [low, high].
name: insertion
episode_seconds: 35.0          # s; the scripted demonstration takes 18-30 s (the search is the variable part)
cameras: [global, palm]        # paper: global + palm-mounted camera
image_size: 96
admittance:                    # AdmittanceConfig fields (paper: M_d = 3, B_d = 270, K_d = 1540)
  mass: 3.0                    # kg
  damping: 270.0               # N s/m
  stiffness: 1540.0            # N/m
  max_deviation_m: 0.02        # m
  max_speed_m_s: 0.25          # m/s
  force_limit_n: 25.0          # N
randomization:
  plug_x_m: [0.40, 0.47]                 # visible: plug (dock) position on the table, world
  plug_y_m: [0.17, 0.23]
  plug_yaw_rad: [-0.5, 0.5]              # visible: prong heading
  hole_x_m: [0.53, 0.58]                 # visible: the tape's centre (nominal hole position), world
  hole_y_m: [-0.08, 0.0]
  board_yaw_rad: [-0.3, 0.3]             # visible: socket heading (the square hole's sides)
  hole_offset_x_m: [-0.004, 0.004]       # hidden: true hole centre minus the marked one, world
  hole_offset_y_m: [-0.004, 0.004]       # hidden
  socket_height_error_m: [-0.003, 0.003] # hidden: board top height minus the nominal one
  plug_friction: [0.3, 0.6]              # hidden: prong-socket friction coefficient
params:
  prong_half_m: 0.005          # a 1 cm square prong ...
  prong_length_m: 0.018        # ... 18 mm long, under the lower collar
  hole_clearance_m: 0.001      # 12 mm square hole: 1 mm each side (yaw tolerance ~11 deg at zero offset)
  socket_half_m: 0.05          # 10 cm square socket board
  socket_height_m: 0.03        # nominal top face height
  socket_floor_m: 0.008        # hole depth 22 mm (> prong): the collar seats on the board
  tape_diameter_m: 0.02        # the blue tape ring (paper: "a 2 cm hole marked with blue tape")
  dock_half_m: 0.02
  dock_hole_half_m: 0.0085     # > prong half diagonal (7.1 mm): the plug stands at any yaw
  dock_height_m: 0.025
  plug_mass_kg: 0.05
  seat_tolerance_m: 0.0015     # success: inserted >= 16.5 mm of 18 mm
  jam_force_n: 30.0            # failure: > 30 N on the socket ...
  jam_time_s: 0.5              # ... for 80 % of a 0.5 s window without going in

# Door opening (paper Sec. V-A "Door Opening (pushing)"): press the lever down with the palm (20-30 N), then
# push the door open along +X. Implemented by admitdiff/sim/tasks/door.py; demonstrator admitdiff/demos/door.py.
# Units SI (m, rad, s, N, N*m, kg). Ranges are uniform [low, high]; docs/tasks.md explains each one.
name: door
episode_seconds: 15.0          # s; the scripted demonstration takes 8-10 s
cameras: [global]              # paper: global camera only
image_size: 96
admittance:                    # AdmittanceConfig fields (paper: M_d = 10, B_d = 900, K_d = 5000)
  mass: 10.0                   # kg
  damping: 900.0               # N s/m
  stiffness: 5000.0            # N/m
  max_deviation_m: 0.03        # |p - p_d| clamp, m
  max_speed_m_s: 0.3           # commanded point speed clamp, m/s
  force_limit_n: 50.0          # N; above it the command backs off along F (control/admittance.py)
randomization:
  door_x_m: [0.60, 0.64]                # visible: door front face x (closed), world (the push ends at EE x <= 0.67; the UR5e stretches out at ~0.71 here)
  door_y_m: [0.02, 0.08]                # visible: door centre y, world
  hinge_damping_nms: [0.3, 1.0]         # hidden: door hinge damping, N m s/rad
  hinge_frictionloss_nm: [0.3, 1.0]     # hidden: door hinge dry friction, N m
  handle_height_error_m: [-0.004, 0.004]  # hidden: true lever height minus the nominal one, m
  handle_stiffness_nm: [1.4, 1.8]       # hidden: lever spring, N m/rad (21.9-28.1 N at the palm to unlatch)
params:
  door_width_m: 0.40
  door_height_m: 0.24          # low: the UR wrist passes ~9 cm above the EE and ~8 cm beyond it in +x
  door_thickness_m: 0.02
  door_mass_kg: 2.0
  handle_height_m: 0.15         # nominal lever axis height above the table
  handle_standoff_m: 0.055      # door face to lever axis
  handle_pivot_from_edge_m: 0.05
  lever_length_m: 0.12
  lever_radius_m: 0.01
  handle_mass_kg: 0.1
  handle_preload_rad: 0.375     # spring reference 0.375 rad above the rest stop
  handle_max_rad: 0.45          # lower stop of the lever
  handle_damping_nms: 0.01
  unlatch_rad: 0.25             # latch releases at this handle angle
  relatch_rad: 0.003            # a closed door (free edge within ~1 mm) with a released handle latches again
  success_hinge_rad: 0.3
  hinge_max_rad: 1.4
  palm_lever_arm_m: 0.04        # pivot to the palm's contact edge (sizes the spring; see docs/tasks.md)

# Drawer opening (paper Sec. V-A "Dragging (pulling)"): hook index + middle fingers behind the bar handle and pull
# the drawer toward the robot (-X) with a steady force. Task: admitdiff/sim/tasks/drawer.py; demonstrator:
# admitdiff/demos/drawer.py. Units SI. Ranges are uniform [low, high]; docs/tasks.md explains each one.
name: drawer
episode_seconds: 15.0          # s; the scripted demonstration takes 8-10 s
cameras: [global]              # paper: global camera only
image_size: 96
admittance:                    # AdmittanceConfig fields (paper: M_d = 6, B_d = 550, K_d = 3000)
  mass: 6.0                    # kg
  damping: 550.0               # N s/m
  stiffness: 3000.0            # N/m
  max_deviation_m: 0.03        # |p - p_d| clamp, m
  max_speed_m_s: 0.3           # m/s
  force_limit_n: 30.0          # N
randomization:
  drawer_x_m: [0.60, 0.66]               # visible: drawer front face x when closed, world
  drawer_y_m: [-0.05, 0.05]              # visible: drawer centre y, world
  slide_frictionloss_n: [3.5, 4.5]       # hidden: slide dry friction, N
  slide_damping_ns_per_m: [5.0, 15.0]    # hidden: slide viscous damping, N s/m (0.25-0.75 N at 5 cm/s)
  handle_height_error_m: [-0.004, 0.004] # hidden: true handle height minus the nominal one, m
  handle_contact_timeconst_s: [0.004, 0.008]  # hidden: handle contact stiffness (geom_solref time constant), s
params:
  drawer_travel_m: 0.12
  front_width_m: 0.30
  front_thickness_m: 0.02
  front_bottom_m: 0.01          # gap above the table: the drawer never touches it
  front_top_above_handle_m: 0.012
  cabinet_depth_m: 0.25
  drawer_mass_kg: 1.0
  handle_height_m: 0.11         # nominal bar axis height above the table
  handle_standoff_m: 0.06       # front face to bar axis (LEAP fingers are ~3.5 cm thick)
  handle_half_length_m: 0.07
  handle_radius_m: 0.008
  success_fraction: 0.8         # opening >= 80 % of the travel

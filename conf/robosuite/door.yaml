# robosuite 1.5.2 `Door` with the UR5e (Robotiq 85 gripper), executed by admitdiff's Executor
# (admitdiff/envs/robosuite_env.py; docs/robosuite.md). Success = robosuite's Door._check_success():
# hinge angle > 0.3 rad. Units SI; positions in robosuite's world frame (z-up; the UR5e base is at
# (-0.56, 0, 0.912) m, the table top at z = 0.8 m).
task: Door
episode_seconds: 50.0          # s: robosuite's default horizon, 1000 control steps at its default 20 Hz
task_check_every: 25           # physics steps between robosuite's own _post_action bookkeeping (20 Hz)
ft_cutoff_hz: 20.0             # Hz, first-order low-pass of the wrench (as admitdiff's own robot)
osc_kp: 1000.0                 # 1/s^2, robosuite OSC_POSE stiffness (its default: 150). The admittance law
osc_damping_ratio: 1.0         # assumes a stiff position-tracking arm: with the UR5e's task-space inertia
                               # (14-41 kg at the poses measured) kp = 1000 gives 14-41 kN/m of servo
                               # stiffness (150: 2-6 kN/m, softer than K_d itself) and 15 mm instead of
                               # 39 mm of peak lag on a 0.23 m/s move (robosuite's OSC has no velocity
                               # feed-forward); see docs/robosuite.md
workspace_low: [-0.56, -0.7, 0.96]  # m, box for the commanded F/T-site position (world): the door is at
workspace_high: [0.29, 0.5, 1.61]   # x ~ -0.20, y ~ -0.33, its handle at z ~ 1.075; the F/T site is 0.145 m
                                    # above the grip site, so the handle is reached with it at z ~ 1.22
robosuite_kwargs:
  use_latch: true              # robosuite's default: the handle must be turned to unlatch the door
admittance:                    # AdmittanceConfig fields. Paper door gains (M_d = 10, B_d = 900, K_d = 5000):
  mass: 10.0                   # kg      (the paper's door is pushed, robosuite's is pulled on its handle);
  damping: 900.0               # N s/m   zeta = 2.0: overdamped, no overshoot into the door
  stiffness: 5000.0            # N/m     in series with the OSC servo (k_s ~ 14-41 kN/m): against a rigid
                               #         surface at p_d the force settles at F_d k_s / (k_s + K)
  max_deviation_m: 0.03        # m, |p - p_d| clamp
  max_speed_m_s: 0.3           # m/s, commanded point speed clamp
  force_limit_n: 50.0          # N, no motion further into a contact above this force

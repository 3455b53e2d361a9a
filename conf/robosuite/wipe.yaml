# robosuite 1.5.2 `Wipe` with the UR5e (robosuite's rigid WipingGripper), executed by admitdiff's Executor
# (admitdiff/envs/robosuite_env.py; docs/robosuite.md). Success = robosuite's Wipe._check_success(): all
# 100 markers wiped. Units SI; positions in robosuite's world frame (z-up; the UR5e base is at
# (-0.41, 0, 0.912) m, the table top at z = 0.90 m).
task: Wipe
episode_seconds: 50.0          # s: robosuite's default horizon, 1000 control steps at its default 20 Hz
task_check_every: 25           # physics steps between robosuite's own _post_action (marker wiping) = 20 Hz,
                               # the rate robosuite itself checks wiping at with its default control_freq
ft_cutoff_hz: 20.0             # Hz, first-order low-pass of the wrench
osc_kp: 1000.0                 # 1/s^2, robosuite OSC_POSE stiffness (its default: 150; see door.yaml): the
osc_damping_ratio: 1.0         # servo stiffness at the table is ~14 kN/m in z (150: ~1.5 kN/m)
workspace_low: [-0.26, -0.45, 0.88]  # m, world: the wiping pad is ~0.015 m below the F/T site, so with the
workspace_high: [0.44, 0.45, 1.41]   # site 2 cm below the table top (0.90) the pad may be commanded 3.5 cm
                                     # into the table: room for pressing (F_d / K) without a runaway
admittance:                    # AdmittanceConfig fields. Paper wipe gains (M_d = 5, B_d = 300, K_d = 2000):
  mass: 5.0                    # kg       zeta = 300 / (2 sqrt(5 * 2000)) = 1.5
  damping: 300.0               # N s/m
  stiffness: 2000.0            # N/m      against the table with p_d on its surface, the steady force is
                               #          F_d k_s / (k_s + K): measured 8.7 N for F_d = 10 N (with osc_kp = 150:
                               #          4.3 N); see docs/robosuite.md
  max_deviation_m: 0.03        # m
  max_speed_m_s: 0.3           # m/s
  force_limit_n: 50.0          # N, below robosuite's 60 N excess-force threshold

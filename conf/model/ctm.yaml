# CTMConfig: consistency-trajectory distillation of the teacher (Kim et al. 2023; Consistency Policy).
num_bins: 18                 # discretized Karras schedule for s <= u < v (few bins: long jumps learn fast)
ode_steps_max: 4             # teacher Heun steps from v to u
k_ctm: 1.0                   # L_cons = k_ctm L_CTM + k_dsm L_DSM
k_dsm: 1.0
dsm_weighting: none          # L_DSM unweighted (paper); edm = lambda(sigma), which swamps L_CTM ~10x
target_decay: 0.95           # EMA decay of the CTM target network
sample_sigmas: []            # [] = one step sigma_max -> sigma_min; e.g. [0.5] chains two steps
gamma: 0.0                   # 0 deterministic chain, 1 re-noise between steps

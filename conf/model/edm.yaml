# EDMConfig (Karras et al. 2022): schedule, preconditioning, training noise, loss (score_metric), Heun sampler.
sigma_min: 0.002
sigma_max: 80.0
sigma_data: 0.5
rho: 7.0
p_mean: -1.2
p_std: 1.2
num_steps: 100               # paper: the teacher is trained "for 100 denoising steps"
loss_weighting: edm          # EDM lambda(sigma) = 1/c_out^2 on the L2; none = unweighted in data space (models/edm.py)
huber_c: 0.005               # pseudo-Huber c = 0.005 sqrt(D_head) of the student's L_CTM (and of score matching with pseudo_huber)
score_metric: pseudo_huber   # score matching's metric: pseudo_huber (the paper's rho) or l2 (EDM, unbiased); models/config.py says why

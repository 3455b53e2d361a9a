# EDMConfig (Karras et al. 2022): schedule, preconditioning, training noise, loss (weighted L2), Heun sampler.
sigma_min: 0.002
sigma_max: 80.0
sigma_data: 0.5
rho: 7.0
p_mean: -1.2
p_std: 1.2
num_steps: 100               # paper: the teacher is trained "for 100 denoising steps"
loss_weighting: edm          # EDM lambda(sigma) = 1/c_out^2 on the L2; none = unweighted in data space (models/edm.py)
huber_c: 0.005               # pseudo-Huber c = 0.005 sqrt(D_head) of the student's L_CTM (and of score matching with pseudo_huber)
score_metric: l2             # score matching's metric: l2 (EDM, unbiased) or pseudo_huber (the paper's rho; before 2ab3a76)

# EDMConfig (Karras et al. 2022): schedule, preconditioning, training noise, pseudo-Huber loss, Heun sampler.
sigma_min: 0.002
sigma_max: 80.0
sigma_data: 0.5
rho: 7.0
p_mean: -1.2
p_std: 1.2
num_steps: 100               # paper: the teacher is trained "for 100 denoising steps"
loss_weighting: edm          # EDM lambda(sigma) inside the metric; none = paper's L_DSM unweighted (models/edm.py)
huber_c: 0.005               # c = 0.005 sqrt(D_head)

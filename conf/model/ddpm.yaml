# DDPMConfig (Diffusion Policy baseline): squared-cosine betas, epsilon prediction, ancestral sampling.
num_train_steps: 100
num_inference_steps: 100
max_beta: 0.999

# UNetConfig for the baselines (Diffusion Policy, Consistency Policy): the plain DP U-Net output.
down_dims: [256, 512, 1024]
kernel_size: 5
n_groups: 8
time_embed_dim: 128
multi_level_fusion: false
multi_head: false

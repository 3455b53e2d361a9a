# UNetConfig for AdmitDiff: Diffusion Policy's U-Net + multi-level fusion + one 4-conv head per action group.
down_dims: [256, 512, 1024]
kernel_size: 5
n_groups: 8
time_embed_dim: 128
multi_level_fusion: true
fusion: sum                  # sum | concat (concat + 1x1 conv)
multi_head: true             # heads pose (9) | fingers (16) | force (3)

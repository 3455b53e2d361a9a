# OptimConfig (admitdiff.training.modules): AdamW + warmup + cosine, EMA of the weights (Diffusion Policy).
lr: 1.0e-4
weight_decay: 1.0e-6
betas: [0.95, 0.999]
warmup_steps: 500
min_lr_ratio: 0.0
ema_power: 0.75
ema_max_decay: 0.9999

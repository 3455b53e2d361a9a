# Diffusion Policy baseline -- DDPM, 100 steps, no force in observation or action, task wipe.
run_dir: runs/wipe/dp
trainer: ../trainer/default.yaml
model:
  class_path: admitdiff.training.modules.DDPMModule
  init_args:
    policy:
      method: dp
      task: wipe
      cameras: [global, palm]
      encoder: ../model/encoder.yaml
      unet: ../model/unet_baseline.yaml
      ddpm: ../model/ddpm.yaml
    optim: ../model/optim.yaml
data:
  data_root: data/wipe
  batch_size: 64
  val_fraction: 0.1

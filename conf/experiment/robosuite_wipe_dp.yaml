# Diffusion Policy baseline -- DDPM, 100 steps, no force in observation or action, task robosuite:wipe (robosuite's own Wipe, UR5e; low-dimensional: no cameras).
run_dir: runs/robosuite_wipe/dp
trainer: ../trainer/default.yaml
model:
  class_path: admitdiff.training.modules.DDPMModule
  init_args:
    policy:
      method: dp
      task: "robosuite:wipe"
      cameras: []
      object_state_dim: 14   # robosuite_env.object_state_dim
      encoder: ../model/encoder.yaml
      unet: ../model/unet_baseline.yaml
      ddpm: ../model/ddpm.yaml
    optim: ../model/optim.yaml
data:
  data_root: data/robosuite_wipe
  batch_size: 64
  val_fraction: 0.1

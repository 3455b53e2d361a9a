# Consistency Policy baseline -- EDM teacher (Heun, 100 steps), task robosuite:wipe (robosuite's own Wipe, UR5e; low-dimensional: no cameras). Distilled by robosuite_wipe_cp_student.yaml.
run_dir: runs/robosuite_wipe/cp_teacher
trainer: ../trainer/default.yaml
model:
  class_path: admitdiff.training.modules.TeacherModule
  init_args:
    policy:
      method: cp
      sampler: teacher
      task: "robosuite:wipe"
      cameras: []
      object_state_dim: 14   # robosuite_env.object_state_dim
      encoder: ../model/encoder.yaml
      unet: ../model/unet_baseline.yaml
      edm: ../model/edm.yaml
      ctm: ../model/ctm.yaml
    optim: ../model/optim.yaml
data:
  data_root: data/robosuite_wipe
  batch_size: 64
  val_fraction: 0.1

# AdmitDiff -- EDM teacher (Heun, 100 steps), task robosuite:door (robosuite's own Door, UR5e; low-dimensional: no cameras). Distilled by robosuite_door_admitdiff_student.yaml.
run_dir: runs/robosuite_door/admitdiff_teacher
trainer: ../trainer/default.yaml
model:
  class_path: admitdiff.training.modules.TeacherModule
  init_args:
    policy:
      method: admitdiff
      sampler: teacher
      task: "robosuite:door"
      cameras: []
      object_state_dim: 8   # robosuite_env.object_state_dim
      encoder: ../model/encoder.yaml
      unet: ../model/unet_admitdiff.yaml
      edm: ../model/edm.yaml
      ctm: ../model/ctm.yaml
    optim: ../model/optim.yaml
data:
  data_root: data/robosuite_door
  batch_size: 64
  val_fraction: 0.1

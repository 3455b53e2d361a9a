# Consistency Policy baseline -- EDM teacher (Heun, 100 steps), task drawer. Distilled by drawer_cp_student.yaml.
run_dir: runs/drawer/cp_teacher
trainer: ../trainer/default.yaml
model:
  class_path: admitdiff.training.modules.TeacherModule
  init_args:
    policy:
      method: cp
      sampler: teacher
      task: drawer
      cameras: [global]
      encoder: ../model/encoder.yaml
      unet: ../model/unet_baseline.yaml
      edm: ../model/edm.yaml
      ctm: ../model/ctm.yaml
    optim: ../model/optim.yaml
data:
  data_root: data/drawer
  batch_size: 64
  val_fraction: 0.1

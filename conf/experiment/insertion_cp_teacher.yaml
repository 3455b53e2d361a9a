# Consistency Policy baseline -- EDM teacher (Heun, 100 steps), task insertion. Distilled by insertion_cp_student.yaml.
run_dir: runs/insertion/cp_teacher
trainer: ../trainer/default.yaml
model:
  class_path: admitdiff.training.modules.TeacherModule
  init_args:
    policy:
      method: cp
      sampler: teacher
      task: insertion
      cameras: [global, palm]
      encoder: ../model/encoder.yaml
      unet: ../model/unet_baseline.yaml
      edm: ../model/edm.yaml
      ctm: ../model/ctm.yaml
    optim: ../model/optim.yaml
data:
  data_root: data/insertion
  batch_size: 64
  val_fraction: 0.1

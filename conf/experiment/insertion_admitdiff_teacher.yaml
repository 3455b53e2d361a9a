# AdmitDiff -- EDM teacher (Heun, 100 steps), task insertion. Distilled by insertion_admitdiff_student.yaml.
run_dir: runs/insertion/admitdiff_teacher
trainer: ../trainer/default.yaml
model:
  class_path: admitdiff.training.modules.TeacherModule
  init_args:
    policy:
      method: admitdiff
      sampler: teacher
      task: insertion
      cameras: [global, palm]
      encoder: ../model/encoder.yaml
      unet: ../model/unet_admitdiff.yaml
      edm: ../model/edm.yaml
      ctm: ../model/ctm.yaml
    optim: ../model/optim.yaml
data:
  data_root: data/insertion
  batch_size: 64
  val_fraction: 0.1

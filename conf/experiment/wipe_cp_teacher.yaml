# Consistency Policy baseline -- EDM teacher (Heun, 100 steps), task wipe. Distilled by wipe_cp_student.yaml.
run_dir: runs/wipe/cp_teacher
trainer: ../trainer/default.yaml
model:
  class_path: admitdiff.training.modules.TeacherModule
  init_args:
    policy:
      method: cp
      sampler: teacher
      task: wipe
      cameras: [global, palm]
      encoder: ../model/encoder.yaml
      unet: ../model/unet_baseline.yaml
      edm: ../model/edm.yaml
      ctm: ../model/ctm.yaml
    optim: ../model/optim.yaml
data:
  data_root: data/wipe
  batch_size: 64
  val_fraction: 0.1

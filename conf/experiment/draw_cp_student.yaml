# Consistency Policy baseline -- CTM student (one-step), distilled from runs/draw/cp_teacher/export, task draw.
run_dir: runs/draw/cp_student
trainer: ../trainer/default.yaml
model:
  class_path: admitdiff.training.modules.StudentModule
  init_args:
    teacher_path: runs/draw/cp_teacher/export
    ctm: ../model/ctm.yaml
    optim: ../model/optim.yaml
data:
  data_root: data/draw
  batch_size: 64
  val_fraction: 0.1

# AdmitDiff -- CTM student (one-step), distilled from runs/door/admitdiff_teacher/export, task door.
run_dir: runs/door/admitdiff_student
trainer: ../trainer/default.yaml
model:
  class_path: admitdiff.training.modules.StudentModule
  init_args:
    teacher_path: runs/door/admitdiff_teacher/export
    ctm: ../model/ctm.yaml
    optim: ../model/optim.yaml
data:
  data_root: data/door
  batch_size: 64
  val_fraction: 0.1

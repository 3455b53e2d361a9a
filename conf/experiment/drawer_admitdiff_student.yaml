# AdmitDiff -- CTM student (one-step), distilled from runs/drawer/admitdiff_teacher/export, task drawer.
run_dir: runs/drawer/admitdiff_student
trainer: ../trainer/default.yaml
model:
  class_path: admitdiff.training.modules.StudentModule
  init_args:
    teacher_path: runs/drawer/admitdiff_teacher/export
    ctm: ../model/ctm.yaml
    optim: ../model/optim.yaml
data:
  data_root: data/drawer
  batch_size: 64
  val_fraction: 0.1

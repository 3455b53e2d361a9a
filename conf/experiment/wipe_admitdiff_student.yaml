# AdmitDiff -- CTM student (one-step), distilled from runs/wipe/admitdiff_teacher/export, task wipe.
run_dir: runs/wipe/admitdiff_student
trainer: ../trainer/default.yaml
model:
  class_path: admitdiff.training.modules.StudentModule
  init_args:
    teacher_path: runs/wipe/admitdiff_teacher/export
    ctm: ../model/ctm.yaml
    optim: ../model/optim.yaml
data:
  data_root: data/wipe
  batch_size: 64
  val_fraction: 0.1

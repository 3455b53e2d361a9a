# AdmitDiff -- CTM student (one-step), distilled from runs/robosuite_door/admitdiff_teacher/export, task robosuite:door (robosuite's own Door, UR5e; low-dimensional: no cameras).
run_dir: runs/robosuite_door/admitdiff_student
trainer: ../trainer/default.yaml
model:
  class_path: admitdiff.training.modules.StudentModule
  init_args:
    teacher_path: runs/robosuite_door/admitdiff_teacher/export
    ctm: ../model/ctm.yaml
    optim: ../model/optim.yaml
data:
  data_root: data/robosuite_door
  batch_size: 64
  val_fraction: 0.1

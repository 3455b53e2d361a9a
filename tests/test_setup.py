"""tools/setup.sh's install check (tools/setup_lib.sh) on scratch venvs: it must not be fooled by the working
directory (a source tree in the cwd looks importable), and it must reinstall when the venv holds another clone.

The scratch venv has no pip of its own: a ``.pth`` line puts the test venv's site-packages on its path, so pip,
setuptools and wheel are there, but ``admitdiff`` is not (a ``.pth`` line adds a folder; the editable-install
hook ``.pth`` files inside that folder are not run).
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LIB = ROOT / "tools" / "setup_lib.sh"
pytestmark = pytest.mark.slow


def _scratch_venv(path: Path) -> Path:
    subprocess.run([sys._base_executable, "-m", "venv", "--without-pip", str(path)], check=True)
    site = next((path / "lib").glob("python3*/site-packages"))
    (site / "host_tools.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    return path


def _lib(fn: str, venv: Path, root: Path, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(["bash", "-c", f'source "{LIB}"; {fn} "$0" "$1"', str(venv), str(root)],
                          cwd=cwd, capture_output=True, text=True)


def _installed_from(venv: Path) -> Path:
    out = subprocess.run([str(venv / "bin" / "python"), "-I", "-c", "import admitdiff; print(admitdiff.__file__)"],
                         cwd="/", capture_output=True, text=True, check=True)
    return Path(out.stdout.strip()).resolve().parents[1]


def _copy_checkout(dst: Path) -> Path:
    for name in ("pyproject.toml", "README.md", "requirements.txt", "requirements-test.txt",
                 "requirements-hardware.txt"):
        shutil.copy(ROOT / name, dst / name)
    shutil.copytree(ROOT / "admitdiff", dst / "admitdiff", ignore=shutil.ignore_patterns("__pycache__"))
    return dst


def test_source_tree_in_cwd_is_not_an_install(tmp_path):
    venv = _scratch_venv(tmp_path / "venv")
    # what the earlier check did: `python -` from the repository root imports the source folder and passes
    naive = subprocess.run([str(venv / "bin" / "python"), "-c", "import admitdiff"], cwd=ROOT)
    assert naive.returncode == 0
    assert _lib("admitdiff_installed", venv, ROOT, cwd=ROOT).returncode == 1
    assert not (venv / "bin" / "admitdiff").exists()


def test_editable_install_happens_from_the_repository_root(tmp_path):
    venv = _scratch_venv(tmp_path / "venv")
    r = _lib("admitdiff_ensure_editable", venv, ROOT, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert "installing this checkout" in r.stderr
    assert (venv / "bin" / "admitdiff").is_file()
    assert _installed_from(venv) == ROOT
    # a second call finds it and installs nothing
    again = _lib("admitdiff_ensure_editable", venv, ROOT, cwd=ROOT)
    assert again.returncode == 0 and "installing" not in again.stderr
    # and the console script runs
    v = subprocess.run([str(venv / "bin" / "admitdiff"), "--version"], cwd="/", capture_output=True, text=True)
    assert v.returncode == 0 and v.stdout.startswith("admitdiff ")


def test_a_venv_installed_from_another_clone_is_reinstalled(tmp_path):
    venv = _scratch_venv(tmp_path / "venv")
    (tmp_path / "other-clone").mkdir()
    other = _copy_checkout((tmp_path / "other-clone").resolve())
    assert _lib("admitdiff_ensure_editable", venv, other, cwd=tmp_path).returncode == 0
    assert _installed_from(venv) == other
    # this checkout, from another folder than its root: not the installed one, so it is installed
    assert _lib("admitdiff_installed", venv, ROOT, cwd=tmp_path).returncode == 1
    r = _lib("admitdiff_ensure_editable", venv, ROOT, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert _installed_from(venv) == ROOT

"""numba's cache with neither the install folder nor HOME writable (calib.numba_cache).

The install is simulated by a copy of the packages whose ``__pycache__`` folders are
regular files (numba cannot create its cache there, whoever runs it, root included); HOME
is a path under a regular file. The copy runs ``linescan calibrate`` in a subprocess.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from calib.numba_cache import ensure_numba_cache, writable

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("calib", "sim", "experiments", "scenes")
#: Runs the CLI from the copy in sys.path[0], not through the editable install's finder.
RUN = ("import sys; sys.meta_path[:] = [f for f in sys.meta_path if 'editable' not in "
       "repr(f)]; sys.path.insert(0, sys.argv.pop(1)); from experiments.cli_main import main; "
       "sys.exit(main(sys.argv[1:]))")


def _unwritable_install(tmp_path) -> Path:
    inst = tmp_path / "install"
    for pkg in PACKAGES:
        shutil.copytree(ROOT / pkg, inst / pkg, ignore=shutil.ignore_patterns("__pycache__"))
        for d in [inst / pkg, *(p for p in (inst / pkg).rglob("*") if p.is_dir())]:
            (d / "__pycache__").write_text("a file, not a folder\n")
    return inst


def _setup(tmp_path, cache_dir=None):
    from calib import synthetic
    from calib.model import TABLE1
    inst = _unwritable_install(tmp_path)
    blocker = tmp_path / "blocker"
    blocker.write_text("HOME and the cache folder lie under this regular file\n")
    synthetic.observe(TABLE1, synthetic.target_points(7)).to_csv(tmp_path / "obs.csv",
                                                                 index=False)
    env = {k: v for k, v in os.environ.items() if not k.startswith(("NUMBA_", "XDG_"))}
    env.update(HOME=str(blocker / "home"), TMPDIR=str(tmp_path / "tmp"),
               PYTHONDONTWRITEBYTECODE="1")
    if cache_dir:
        env["NUMBA_CACHE_DIR"] = str(blocker / "numba")
    (tmp_path / "tmp").mkdir()
    argv = [str(inst), "calibrate", str(tmp_path / "obs.csv"), "--out", str(tmp_path / "m.json")]
    return env, argv


@pytest.mark.slow
@pytest.mark.parametrize("cache_dir", [None, "under-a-file"])
def test_a_verb_runs_with_install_and_home_unwritable(tmp_path, cache_dir):
    env, argv = _setup(tmp_path, cache_dir)
    r = subprocess.run([sys.executable, "-c", RUN, *argv], capture_output=True, text=True,
                       env=env, timeout=300)
    assert r.returncode == 0, r.stderr[-800:]
    notes = [ln for ln in r.stderr.splitlines() if "numba" in ln]
    assert len(notes) == 1 and "no writable folder for numba's cache" in notes[0], r.stderr
    assert f"caching in {tmp_path / 'tmp'}" in notes[0]
    assert "internal error" not in r.stderr and (tmp_path / "m.json").is_file()
    assert any((tmp_path / "tmp").rglob("*.nbi")), "nothing cached in the fallback folder"


@pytest.mark.slow
def test_without_any_writable_folder_it_runs_uncached(tmp_path):
    env, argv = _setup(tmp_path)
    no_tmp = RUN.replace("from experiments", "import calib.numba_cache as nc; "
                         f"nc.tempfile.gettempdir = lambda: {str(tmp_path / 'blocker')!r}; "
                         "from experiments")
    r = subprocess.run([sys.executable, "-c", no_tmp, *argv], capture_output=True, text=True,
                       env=env, timeout=300)
    assert r.returncode == 0, r.stderr[-800:]
    assert "running uncached" in r.stderr and (tmp_path / "m.json").is_file()
    assert not any(tmp_path.rglob("*.nbi"))


def test_nothing_changes_when_a_cache_folder_is_writable(tmp_path, monkeypatch):
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "nb"))
    assert ensure_numba_cache() is None and os.environ["NUMBA_CACHE_DIR"] == str(tmp_path / "nb")


def test_writable_is_false_under_a_regular_file(tmp_path):
    (tmp_path / "f").write_text("x")
    assert writable(tmp_path / "d") and not writable(tmp_path / "f" / "d")

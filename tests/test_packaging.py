"""Assets and task files reach the installed wheel and are found through the one resolver."""

import os
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

from vihope.resources import resource_path

ROOT = Path(__file__).resolve().parents[1]


def test_resolver_finds_tasks_and_names_tried_paths():
    assert resource_path("tasks", "tracking/quick.toml").is_file()
    with pytest.raises(FileNotFoundError, match="nothing_here.bin"):
        resource_path("assets", "nothing_here.bin")
    with pytest.raises(ValueError, match="kind"):
        resource_path("models", "x")


@pytest.mark.slow
def test_wheel_installs_and_makes_the_env(tmp_path):
    dist = tmp_path / "dist"
    subprocess.run([sys.executable, "-m", "build", "--wheel", "--outdir", str(dist), str(ROOT)],
                   check=True, capture_output=True)
    wheel = next(dist.glob("*.whl"))
    names = zipfile.ZipFile(wheel).namelist()
    for rel in ("tasks/tracking/quick.toml",):
        assert f"vihope/_data/{rel}" in names, f"{rel} missing from the wheel"
    shipped = [p.relative_to(ROOT).as_posix() for p in (ROOT / "assets").rglob("*") if p.is_file()]
    for rel in shipped:
        assert f"vihope/_data/{rel}" in names, f"{rel} missing from the wheel"
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    py = venv / "bin" / "python"
    # Reuse this interpreter's dependencies (a plain path entry: its editable-install hooks stay off,
    # so `vihope` can only come from the wheel).
    site = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                          check=True, capture_output=True, text=True).stdout.strip()
    Path(site, "deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    subprocess.run([str(py), "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation", str(wheel)],
                   check=True, capture_output=True)
    code = ("import gymnasium as gym, vihope_env, vihope.resources as r; "
            "e = gym.make('ViHOPE-InHand-v0', image_size=(32, 32)); o, i = e.reset(seed=0); "
            "p = r.resource_path('tasks', 'tracking/quick.toml'); "
            "assert 'site-packages' in str(p), p; print('ok', o['rgb'].shape)")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    out = subprocess.run([str(py), "-c", code], cwd=tmp_path, capture_output=True, text=True, env=env)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "ok (32, 32, 3)" in out.stdout

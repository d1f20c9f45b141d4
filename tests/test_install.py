"""A real (non-editable) installation: the package carries its data and needs no torch.

``pip install .`` into a fresh virtual environment (it sees this environment's
dependencies, so nothing is downloaded), then ``woolview register --preset dense``
on the sample pair from a folder outside the checkout, with torch made
unimportable: the shipped classifier must load from the installed package.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.slow

RUN = """
import sys
sys.modules["torch"] = None  # any import of torch now fails
import woolview
from woolview.cli import main
print("WOOLVIEW", woolview.__file__)
try:
    main(sys.argv[1:])
finally:
    print("TORCH", sys.modules.get("torch") is not None)
"""


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    base = tmp_path_factory.mktemp("install")
    src = base / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(ROOT / name, src / name)
    shutil.copytree(ROOT / "woolview", src / "woolview",
                    ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    env_dir = base / "venv"
    venv.EnvBuilder(system_site_packages=True, with_pip=False).create(env_dir)
    python = env_dir / "bin" / "python"
    run = subprocess.run(
        [sys.executable, "-m", "pip", "--python", str(python), "install", "--no-deps",
         "--no-build-isolation", "--no-index", "-q", str(src)],
        capture_output=True, text=True, timeout=600)
    if run.returncode != 0 and "no such option: --python" in run.stderr:
        venv.EnvBuilder(system_site_packages=True, with_pip=True, clear=True).create(env_dir)
        run = subprocess.run(
            [str(python), "-m", "pip", "install", "--no-deps", "--no-build-isolation",
             "--no-index", "-q", str(src)], capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stdout + run.stderr
    return python


def test_register_dense_from_an_installed_package_without_torch(installed, tmp_path):
    out = tmp_path / "out"
    run = subprocess.run(
        [str(installed), "-c", RUN, "register", str(ROOT / "sample_data" / "before.png"),
         str(ROOT / "sample_data" / "after.png"), "-o", str(out), "--preset", "dense", "-q"],
        cwd=tmp_path, capture_output=True, text=True, timeout=600,
        env={"PATH": "/usr/bin:/bin", "HOME": str(tmp_path), "NUMBA_CACHE_DIR": str(tmp_path / "nb")})
    assert run.returncode == 0, run.stdout + run.stderr
    where = next(line for line in run.stdout.splitlines() if line.startswith("WOOLVIEW"))
    assert str(installed.parents[1]) in where, where  # the installed copy, not the checkout
    assert "TORCH False" in run.stdout
    report = json.loads((out / "report.json").read_text())
    assert report["preset"] == "dense" and report["counts"]["dense_matches"] > 0
    assert (out / "registration.npz").is_file()

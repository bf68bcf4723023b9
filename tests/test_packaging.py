"""The package people install: an sdist and a wheel built from it with no deprecation warning,
the wheel installed into a clean virtual environment, and the CLI run from there (not from the
checkout): its version, and a native walk compiled from the C sources the wheel carries."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import tarfile
import zipfile
from pathlib import Path

import pytest

import rimless

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow
C_SOURCES = ("rimless/native/loop.c", "rimless/native/driver.c", "rimless/native/brentq.c",
             "rimless/envs/vec2d.c", "rimless/sim3d/measure.c")


def _run(cmd, **kw) -> subprocess.CompletedProcess:
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600, **kw)
    assert r.returncode == 0, f"{cmd}:\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
    return r


def test_sdist_and_wheel_install_into_a_clean_venv_and_run(tmp_path):
    dist = tmp_path / "dist"
    # a copy of the source tree, so that building writes nothing into the checkout (its
    # egg-info is the editable install's, read by the tests running beside this one)
    source = tmp_path / "source"
    shutil.copytree(ROOT, source, ignore=shutil.ignore_patterns(
        ".git", ".venv", "out", "site", "build", "dist", "*.egg-info", "__pycache__",
        ".pytest_cache", ".ruff_cache", ".hypothesis", "*.so"))
    # the sdist, then the wheel built from the unpacked sdist (what `python -m build` does)
    r = _run([sys.executable, "-m", "build", "--no-isolation", "--outdir", str(dist),
              str(source)])
    assert "deprecat" not in (r.stdout + r.stderr).lower(), r.stdout + r.stderr
    v = rimless.__version__
    sdist, = dist.glob(f"rimless-{v}.tar.gz")
    wheel, = dist.glob(f"rimless-{v}-py3-none-any.whl")
    with tarfile.open(sdist) as tar:
        names = tar.getnames()
    top = f"rimless-{v}/"
    shipped = ["CHANGELOG.md", "CITATION.cff", "LICENSE", "README.md", "mkdocs.yml",
               "docs/tutorials/01-walk.md", "tests/test_docs.py"]
    for name in [f"src/{c}" for c in C_SOURCES] + shipped:
        assert top + name in names, name
    with zipfile.ZipFile(wheel) as z:
        inside = set(z.namelist())
        meta = next(n for n in inside if n.endswith(".dist-info/METADATA"))
        metadata = z.read(meta).decode()
    assert set(C_SOURCES) <= inside
    assert f"Version: {v}" in metadata and "License-Expression: MIT" in metadata

    # a clean venv with only the wheel; the dependencies come from this interpreter's
    # site-packages as a plain path entry (no .pth of it is processed, so the checkout's
    # editable install stays invisible)
    venv = tmp_path / "venv"
    _run([sys.executable, "-m", "venv", str(venv)])
    py = venv / "bin" / "python"
    r = _run([str(py), "-m", "pip", "install", "--no-deps", "--no-index", str(wheel)])
    assert "deprecat" not in (r.stdout + r.stderr).lower(), r.stdout + r.stderr
    site = _run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"]
                ).stdout.strip()
    (Path(site) / "zz_dependencies.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    env = {k: val for k, val in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["RIMLESS_CACHE_DIR"] = str(tmp_path / "cache")  # compile from the installed sources
    work = tmp_path / "elsewhere"
    work.mkdir()
    where = _run([str(py), "-c", "import rimless; print(rimless.__file__)"], cwd=work, env=env)
    assert where.stdout.strip().startswith(str(venv)), where.stdout
    out = _run([str(venv / "bin" / "rimless"), "--version"], cwd=work, env=env).stdout
    assert out.strip() == f"rimless {v}"
    walk = _run([str(py), "-c",
                 "import json; from rimless.params import make_config; "
                 "from rimless.native import simulate_native; "
                 "t = simulate_native(make_config('paper-2d', {'controller': 'ozc'})); "
                 "print(json.dumps(t.summary()))"], cwd=work, env=env)
    summary = json.loads(walk.stdout.strip().splitlines()[-1])
    assert summary["status"] == "ok" and summary["steps"] == 20
    assert any((tmp_path / "cache").rglob("*.so")), "the native walk compiled nothing"

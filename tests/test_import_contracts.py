"""The import layers of pyproject.toml ([tool.importlinter]) hold, and a broken one is caught.

lint-imports (import-linter, on grimp's import graph) counts an import inside a function as much
as one at module level, and leaves out imports under ``if TYPE_CHECKING:`` (they never run).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LINT = Path(sys.executable).with_name("lint-imports")

pytestmark = pytest.mark.skipif(not LINT.exists(), reason="import-linter is not installed "
                                "(pip install -e '.[dev]')")


def _lint(cwd: Path, src: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(src)}
    return subprocess.run([str(LINT), "--no-cache", "--config", str(cwd / "pyproject.toml")],
                          cwd=cwd, env=env, capture_output=True, text=True, timeout=120)


def test_the_tree_keeps_every_import_contract():
    r = _lint(ROOT, ROOT / "src")
    assert r.returncode == 0, r.stdout + r.stderr
    assert "0 broken" in r.stdout


@pytest.fixture
def tree_copy(tmp_path):
    """A copy of src/rimless and pyproject.toml to break on purpose."""
    shutil.copytree(ROOT / "src" / "rimless", tmp_path / "src" / "rimless",
                    ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    return tmp_path


def _add_to_model(tree: Path, text: str) -> None:
    mech = tree / "src" / "rimless" / "model" / "mechanics.py"
    mech.write_text(mech.read_text() + text)


def test_an_import_inside_a_function_breaks_the_layers(tree_copy):
    # the model (near the bottom) reaching up to the sweep engine, hidden in a function
    _add_to_model(tree_copy, "\n\ndef _sneaky():\n    import rimless.experiments  # noqa\n")
    r = _lint(tree_copy, tree_copy / "src")
    assert r.returncode != 0
    out = r.stdout
    assert "rimless layers" in out and "BROKEN" in out
    assert "rimless.model is not allowed to import rimless.experiments" in out
    assert "rimless.model.mechanics -> rimless.experiments" in out
    # ... and it closes a cycle (experiments -> ... -> model -> experiments)
    assert "no import cycles" in out and "Contracts: 0 kept, 2 broken." in out


def test_a_type_checking_import_does_not_count(tree_copy):
    _add_to_model(tree_copy, "\n\nfrom typing import TYPE_CHECKING\n\nif TYPE_CHECKING:\n"
                             "    import rimless.experiments  # noqa\n")
    r = _lint(tree_copy, tree_copy / "src")
    assert r.returncode == 0, r.stdout + r.stderr

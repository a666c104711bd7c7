# `cmake --install` puts the module where its Python finds it under the prefix; it imports from
# there alone, and the example notebook runs top to bottom.
import os
import pathlib
import shutil
import subprocess
import sys

import pytest

import matryoshka as mk

BUILD = pathlib.Path(mk.__file__).resolve().parent.parent
SOURCE = pathlib.Path(__file__).resolve().parent.parent.parent


def test_cmake_install_puts_an_importable_module(tmp_path):
    cmake = shutil.which("cmake")
    if not cmake or not (BUILD / "CMakeCache.txt").exists():
        pytest.skip("no cmake or no build tree beside the module")
    subprocess.run([cmake, "--install", str(BUILD), "--prefix", str(tmp_path)], check=True, capture_output=True)
    found = list(tmp_path.rglob("matryoshka*.so"))
    assert len(found) == 1, found
    env = dict(os.environ, PYTHONPATH=str(found[0].parent))
    out = subprocess.run([sys.executable, "-c", "import matryoshka as mk; print(mk.__file__, issubclass(mk.Error, RuntimeError))"],
                         env=env, capture_output=True, text=True, check=True, cwd=tmp_path).stdout
    assert out.startswith(str(found[0])) and out.strip().endswith("True")


def test_example_notebook_runs_top_to_bottom(tmp_path):
    env = dict(os.environ, MATRYOSHKA_EXAMPLE_DIR=str(tmp_path), MATRYOSHKA_EXAMPLE_QUICK="1")
    result = subprocess.run([sys.executable, str(SOURCE / "examples" / "notebook.py")], env=env, capture_output=True,
                            text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert "active cells" in result.stdout
    assert list(tmp_path.glob("*.png"))

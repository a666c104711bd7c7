# Shared fixtures for the Python suite: the module, the CLI built beside it, the shared data folder.
import os
import pathlib
import subprocess

import numpy as np
import pytest

import matryoshka as mk

HERE = pathlib.Path(__file__).resolve().parent
SOURCE = HERE.parent.parent


def shared_data():
    return pathlib.Path(os.environ.get("MATRYOSHKA_SHARED_DATA", SOURCE.parent / "shared" / "data"))


def shared_file(relative):
    """A file under ../shared/data, or a skip when it is absent."""
    path = shared_data() / relative
    if not path.exists():
        pytest.skip(f"shared data absent: {relative}")
    return path


def cli_path():
    env = os.environ.get("MATRYOSHKA_CLI")
    if env:
        return env
    # PYTHONPATH=build/python: the CLI is build/matryoshka.
    return str(pathlib.Path(mk.__file__).resolve().parent.parent / "matryoshka")


def run_cli(*args, check=True):
    result = subprocess.run([cli_path(), *map(str, args)], capture_output=True, text=True)
    if check and result.returncode != 0:
        raise AssertionError(f"matryoshka {' '.join(map(str, args))} failed: {result.stderr}")
    return result


def brute_force_cells(array, q):
    """Active cells of a [z, y, x] array: min <= q <= max over each cell's 8 corners, as (x, y, z) rows."""
    a = np.asarray(array)
    corners = [a[z:z + a.shape[0] - 1, y:y + a.shape[1] - 1, x:x + a.shape[2] - 1]
               for z in (0, 1) for y in (0, 1) for x in (0, 1)]
    lo = np.minimum.reduce(corners)
    hi = np.maximum.reduce(corners)
    z, y, x = np.nonzero((lo <= q) & (q <= hi))
    return np.stack([x, y, z], axis=1).astype(np.uint32)


def as_set(cells):
    return set(map(tuple, np.asarray(cells).tolist()))


def cell_keys(cells):
    """Sorted 64-bit keys of (x, y, z) rows: set comparison in numpy, for millions of cells."""
    c = np.asarray(cells, dtype=np.uint64)
    return np.sort(c[:, 0] | (c[:, 1] << np.uint64(21)) | (c[:, 2] << np.uint64(42)))


def assert_same_cells(got, want, what=""):
    g, w = cell_keys(got), cell_keys(want)
    assert len(np.unique(g)) == len(g), f"{what}: a cell was delivered twice"
    assert len(g) == len(w) and np.array_equal(g, w), f"{what}: {len(g)} cells, brute force {len(w)}"


@pytest.fixture
def cli():
    return run_cli

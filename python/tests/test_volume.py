# Volumes: v[...] against the array the file was written from (every dtype, odd shapes, slices
# that cross bricks), slab writing, header statistics, the bricks a region read touches.
import os

import numpy as np
import pytest

import matryoshka as mk

DTYPES = [np.uint8, np.uint16, np.int16, np.float32, np.float64]


def random_array(rng, shape, dtype):
    if np.issubdtype(dtype, np.integer):
        info = np.iinfo(dtype)
        return rng.integers(info.min, info.max, size=shape, endpoint=True, dtype=dtype)
    return (rng.standard_normal(shape) * 1e3).astype(dtype)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("encoding", ["raw", "zstd"])
def test_slices_equal_the_written_array(tmp_path, dtype, encoding):
    rng = np.random.default_rng(hash((np.dtype(dtype).name, encoding)) % 2**32)
    a = random_array(rng, (13, 10, 17), dtype)  # [z, y, x], odd, several bricks of 4 per axis
    path = tmp_path / "v.vol"
    mk.write_volume(str(path), a, spacing=(0.5, 1.0, 2.0), origin=(1, 2, 3), encoding=encoding, brick=4)
    v = mk.open_volume(str(path))
    assert v.dims == (17, 10, 13)
    assert v.shape == a.shape
    assert v.dtype == np.dtype(dtype)
    assert v.spacing == (0.5, 1.0, 2.0)
    assert v.origin == (1.0, 2.0, 3.0)
    assert v.path == str(path)
    assert v.min == a.min() and v.max == a.max()
    assert v.mean == pytest.approx(float(a.astype(np.float64).mean()), rel=1e-12, abs=1e-9)
    full = v[...]
    assert full.dtype == np.dtype(dtype) and full.shape == a.shape
    np.testing.assert_array_equal(full, a)
    keys = [np.s_[:], np.s_[3], np.s_[3:9], np.s_[1:12, 2:9, 3:16], np.s_[:, 5, :], np.s_[..., 4], np.s_[-4:, :-3, -1],
            np.s_[::3, 1::2, ::5], np.s_[2, 3, 4], np.s_[-1, -1, -1], np.s_[5:5], np.s_[20:], np.s_[..., 3:4, :]]
    for _ in range(40):
        z0, z1 = sorted(rng.integers(0, 14, 2))
        y0, y1 = sorted(rng.integers(0, 11, 2))
        x0, x1 = sorted(rng.integers(0, 18, 2))
        keys.append(np.s_[z0:z1, y0:y1, x0:x1])
    for key in keys:
        got, want = v[key], a[key]
        if np.ndim(want) == 0:
            assert got == want
        else:
            assert got.shape == want.shape, key
            np.testing.assert_array_equal(got, want, err_msg=str(key))


def test_region_reads_only_the_bricks_it_touches(tmp_path):
    a = np.arange(40 * 36 * 33, dtype=np.uint16).reshape(33, 36, 40)
    mk.write_volume(str(tmp_path / "v.vol"), a, brick=8)
    # Independent count: along an axis of n voxels brick b owns voxels [8b, 8b+8), the last brick
    # (index (n-2)//8) also the top voxel.
    def bricks(lo, hi, n):
        last = (n - 2) // 8
        return len({min(i // 8, last) for i in range(lo, hi)})
    for (z0, z1), (y0, y1), (x0, x1) in [((0, 1), (0, 1), (0, 1)), ((7, 9), (8, 8 + 1), (30, 40)), ((0, 33), (10, 12), (0, 40)),
                                         ((32, 33), (35, 36), (39, 40))]:
        v = mk.open_volume(str(tmp_path / "v.vol"))
        np.testing.assert_array_equal(v[z0:z1, y0:y1, x0:x1], a[z0:z1, y0:y1, x0:x1])
        expected = bricks(x0, x1, 40) * bricks(y0, y1, 36) * bricks(z0, z1, 33)
        assert v.bricks_touched == expected
        # Every brick of this volume is raw: its stored bytes are its voxels (apron included).
        assert v.bytes_touched <= expected * 9 * 9 * 9 * 2


def test_slabs_write_the_same_file_as_the_array(tmp_path):
    rng = np.random.default_rng(3)
    a = random_array(rng, (37, 12, 9), np.float32)
    mk.write_volume(str(tmp_path / "whole.vol"), a, brick=8, encoding="zstd")
    # Uneven slabs, a 2-D slice among them, from a generator.
    bounds = [0, 1, 5, 17, 18, 30, 37]

    def slabs():
        for lo, hi in zip(bounds, bounds[1:]):
            yield a[lo] if hi - lo == 1 else a[lo:hi]

    seen = []
    mk.write_volume(str(tmp_path / "slabs.vol"), slabs(), dims=(9, 12, 37), dtype="f32", brick=8, encoding="zstd",
                    progress=lambda label, done, total: seen.append((done, total)))
    assert (tmp_path / "whole.vol").read_bytes() == (tmp_path / "slabs.vol").read_bytes()
    assert seen[-1] == (37, 37)
    np.testing.assert_array_equal(mk.open_volume(str(tmp_path / "slabs.vol"))[...], a)
    # numpy dtypes work as dtype= too.
    mk.write_volume(str(tmp_path / "np.vol"), iter([a]), dims=(9, 12, 37), dtype=np.float32, brick=8, encoding="zstd")
    assert (tmp_path / "np.vol").read_bytes() == (tmp_path / "whole.vol").read_bytes()


def test_non_contiguous_arrays_are_written_as_seen(tmp_path):
    a = np.arange(6 * 7 * 8, dtype=np.int16).reshape(8, 7, 6)
    view = a.transpose(2, 1, 0)[::-1]  # (6, 7, 8), strided and reversed
    mk.write_volume(str(tmp_path / "t.vol"), view)
    np.testing.assert_array_equal(mk.open_volume(str(tmp_path / "t.vol"))[...], view)


def test_bad_arguments_raise_clear_errors(tmp_path):
    out = str(tmp_path / "x.vol")
    a = np.zeros((4, 5, 6), np.uint8)
    with pytest.raises(ValueError, match="3-D"):
        mk.write_volume(out, np.zeros((2, 3, 4, 5), np.uint8))
    with pytest.raises(TypeError, match="int32"):
        mk.write_volume(out, np.zeros((3, 3, 3), np.int32))
    with pytest.raises(TypeError, match="does not match"):
        mk.write_volume(out, a, dtype="u16")
    with pytest.raises(TypeError):
        mk.write_volume(out, a, colour="red")  # unknown keyword
    with pytest.raises(ValueError, match="encoding"):
        mk.write_volume(out, a, encoding="lz4")
    with pytest.raises(mk.Error, match="brick edge 3"):
        mk.write_volume(out, a, brick=3)
    with pytest.raises(mk.Error, match="NaN and Inf voxels are refused"):
        mk.write_volume(out, np.full((3, 3, 3), np.nan, np.float32))
    with pytest.raises(TypeError, match="dims="):
        mk.write_volume(out, [a])
    with pytest.raises(TypeError, match="slab 1 has dtype u16"):
        mk.write_volume(out, [a[:2], a[2:].astype(np.uint16)], dims=(6, 5, 4), dtype="u8")
    with pytest.raises(ValueError, match=r"slab 0 has shape \(2, 5, 7\)"):
        mk.write_volume(out, [np.zeros((2, 5, 7), np.uint8)], dims=(6, 5, 4), dtype="u8")
    with pytest.raises(ValueError, match="more than dims z = 4"):
        mk.write_volume(out, [a, a[:1]], dims=(6, 5, 4), dtype="u8")
    with pytest.raises(mk.Error, match="input ended after 3 of 4 slices"):
        mk.write_volume(out, [a[:3]], dims=(6, 5, 4), dtype="u8")

    def failing():
        yield a[:2]
        raise KeyError("source gone")

    with pytest.raises(KeyError):
        mk.write_volume(out, failing(), dims=(6, 5, 4), dtype="u8")
    assert os.listdir(tmp_path) == []  # nothing half-written is left behind

    with pytest.raises(mk.Error, match="nope.vol"):
        mk.open_volume(str(tmp_path / "nope.vol"))
    mk.write_volume(out, a)
    v = mk.open_volume(out)
    with pytest.raises(ValueError, match="negative steps"):
        v[::-1]
    with pytest.raises(IndexError, match="out of range for z"):
        v[4]
    with pytest.raises(IndexError, match="too many indices"):
        v[0, 0, 0, 0]
    with pytest.raises(TypeError, match="integer or a slice"):
        v["a"]
    with pytest.raises(TypeError):
        v[1.5]
    # A corrupt header is refused with the field named.
    data = bytearray(open(out, "rb").read())
    data[40] ^= 0xFF
    bad = tmp_path / "bad.vol"
    bad.write_bytes(bytes(data))
    with pytest.raises(mk.Error, match="bad.vol"):
        mk.open_volume(str(bad))
    assert issubclass(mk.Error, RuntimeError)


def test_generate_matches_the_cli(tmp_path, cli):
    mk.generate(str(tmp_path / "py.vol"), "torus", dims=(20, 17, 15), dtype="u16")
    cli("generate", "torus", "--dims", 20, 17, 15, "--type", "u16", "-o", tmp_path / "cli.vol")
    assert (tmp_path / "py.vol").read_bytes() == (tmp_path / "cli.vol").read_bytes()
    with pytest.raises(ValueError, match="unknown field"):
        mk.generate(str(tmp_path / "x.vol"), "cube")


def test_hdf5_import_runs_in_a_child_process(tmp_path):
    """libhdf5 can crash on a hostile file: import_file reads HDF5 in a child process (the CLI's
    executable), so a crash is an exception, not the end of Python; a good file gives the bytes it
    gives in this process, and the child's progress reaches the callback."""
    source = os.path.join(os.path.dirname(__file__), "..", "..", "fuzz")
    seed = os.path.join(source, "corpus", "hdf5", "f32.h5")  # written by libhdf5 (fuzz/fuzz_hdf5.cpp)
    calls = []
    report = mk.import_file(seed, str(tmp_path / "child.vol"), brick=8,
                            progress=lambda label, done, total: calls.append((label, done, total)))
    mk.import_file(seed, str(tmp_path / "here.vol"), brick=8, isolate=False)
    assert (tmp_path / "child.vol").read_bytes() == (tmp_path / "here.vol").read_bytes()
    assert report["dims"] == (4, 3, 5) and report["type"] == "f32" and report["format"] == "hdf5"
    assert calls and calls[-1][0].startswith("import ") and calls[-1][1] == calls[-1][2]
    crasher = os.path.join(source, "third-party-findings", "hdf5", "visit-null-read")
    with pytest.raises(mk.Error, match="the HDF5 reader crashed on this file"):
        mk.import_file(crasher, str(tmp_path / "crash.vol"), format="hdf5")
    assert not (tmp_path / "crash.vol").exists()
    with pytest.raises(mk.Error, match="no dataset|not found|nowhere"):
        mk.import_file(seed, str(tmp_path / "x.vol"), dataset="/nowhere")

# Trees: t.query(q) equals a numpy brute force over each cell's 8 corners, for every variant, on
# random u16/f32 arrays and the shared u8 volumes (read by numpy, not by the library).
import gzip

import numpy as np
import pytest

import matryoshka as mk
from conftest import as_set, assert_same_cells, brute_force_cells, shared_file

VARIANTS = ["normal", "grouped", "ordered", "compact"]


@pytest.mark.parametrize("dtype", [np.uint16, np.float32])
def test_query_equals_brute_force_on_random_arrays(tmp_path, dtype):
    rng = np.random.default_rng(11)
    shape = (19, 23, 21)  # [z, y, x]
    if dtype == np.uint16:
        a = rng.integers(0, 600, size=shape, dtype=np.uint16)
        isovalues = [0, 1, 250, 299.5, 300, 599, 600, 1000]
    else:
        a = rng.standard_normal(shape).astype(np.float32)
        isovalues = [-3.0, -0.5, 0.0, float(a.flat[77]), 0.25, 2.5, 10.0]
    mk.write_volume(str(tmp_path / "r.vol"), a, brick=8)
    for variant in VARIANTS:
        tree_path = str(tmp_path / f"{variant}.tree")
        mk.preprocess(str(tmp_path / "r.vol"), tree_path, tree=variant)
        t = mk.open_tree(tree_path)
        assert t.variant == variant
        assert t.cells == 18 * 22 * 20
        for q in isovalues:
            cells = t.query(q)
            assert cells.dtype == np.uint32 and cells.ndim == 2 and cells.shape[1] == 3
            got = as_set(cells)
            assert len(got) == len(cells), "a cell was delivered twice"
            assert got == as_set(brute_force_cells(a, q)), (variant, q)
            assert t.count(q) == len(cells)


def u8_volume(relative, shape):
    path = shared_file(relative)
    raw = gzip.open(path).read() if path.suffix == ".gz" else path.read_bytes()
    return np.frombuffer(raw, np.uint8).reshape(shape)


@pytest.mark.parametrize("name,raw,nhdr,shape,variants", [
    ("bucky", "bucky/Bucky_32x32x32_uint8.raw", "bucky/Bucky_32x32x32_uint8.nhdr", (32, 32, 32), VARIANTS),
    ("neghip", "neghip/vtk_neghip_66x66x66_uint8.raw", "neghip/vtk_neghip_66x66x66_uint8.nhdr", (66, 66, 66), VARIANTS),
    ("aneurism", "aneurism/aneurism.raw.gz", "aneurism/aneurism.nhdr", (256, 256, 256), ["ordered", "compact"]),
])
def test_query_equals_brute_force_on_shared_u8_volumes(tmp_path, name, raw, nhdr, shape, variants):
    a = u8_volume(raw, shape)
    report = mk.import_file(str(shared_file(nhdr)), str(tmp_path / f"{name}.vol"))
    assert report["dims"] == shape[::-1] and report["type"] == "u8"
    for variant in variants:
        mk.preprocess(str(tmp_path / f"{name}.vol"), str(tmp_path / f"{name}.{variant}.tree"), tree=variant)
        t = mk.open_tree(str(tmp_path / f"{name}.{variant}.tree"))
        for q in [1, 56, 120, 200]:
            assert_same_cells(t.query(q), brute_force_cells(a, q), f"{name} {variant} q={q}")


def test_tree_properties_and_errors(tmp_path):
    a = np.random.default_rng(5).integers(0, 255, size=(9, 10, 11), dtype=np.uint8)
    mk.write_volume(str(tmp_path / "a.vol"), a)
    progress = []
    report = mk.preprocess(str(tmp_path / "a.vol"), str(tmp_path / "a.tree"), tree="grouped", memory=1 << 26,
                           threads=1, progress=lambda label, done, total: progress.append((label, done, total)))
    assert report["records"] > 0 and progress and progress[-1][1] == progress[-1][2]
    t = mk.open_tree(str(tmp_path / "a.tree"))  # finds a.vol beside it
    info = t.info()
    assert t.variant == info["tree"] == "grouped"
    assert t.cells == info["cells"] == 8 * 9 * 10
    assert t.bytes_per_cell == pytest.approx(info["bytes"] / info["cells"])
    assert t.isovalue_range == tuple(info["isovalue_range"])
    assert t.volume.path == str(tmp_path / "a.vol")

    with pytest.raises(ValueError, match="unknown tree"):
        mk.preprocess(str(tmp_path / "a.vol"), str(tmp_path / "b.tree"), tree="octree")
    with pytest.raises(TypeError):
        mk.preprocess(str(tmp_path / "a.vol"), str(tmp_path / "b.tree"), variant="normal")
    with pytest.raises(mk.Error, match="missing.vol"):
        mk.preprocess(str(tmp_path / "missing.vol"), str(tmp_path / "b.tree"))
    with pytest.raises(TypeError, match="number"):
        t.query("56")
    with pytest.raises(ValueError, match="finite"):
        t.count(float("nan"))

    # A progress callback that raises aborts the build and leaves no file.
    def stop(label, done, total):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        mk.preprocess(str(tmp_path / "a.vol"), str(tmp_path / "c.tree"), progress=stop)
    assert not (tmp_path / "c.tree").exists()

    # A tree of another volume is refused.
    mk.write_volume(str(tmp_path / "other.vol"), a[:, :, ::-1].copy())
    with pytest.raises(mk.Error, match="a.tree"):
        mk.open_tree(str(tmp_path / "a.tree"), volume=str(tmp_path / "other.vol"))
    # A corrupt tree: every byte flipped in turn over the header and section table must be refused
    # or answer exactly, never crash.
    data = (tmp_path / "a.tree").read_bytes()
    corrupt = tmp_path / "corrupt.tree"
    refused = 0
    for offset in range(0, min(len(data), 512), 7):
        changed = bytearray(data)
        changed[offset] ^= 0x5A
        corrupt.write_bytes(bytes(changed))
        try:
            ct = mk.open_tree(str(corrupt), volume=t.volume)
            assert as_set(ct.query(100)) == as_set(brute_force_cells(a, 100))
        except mk.Error as e:
            assert "corrupt.tree" in str(e) and "\n" not in str(e)
            refused += 1
    assert refused > 0
    corrupt.write_bytes(data[: len(data) // 2])
    with pytest.raises(mk.Error, match="corrupt.tree"):
        mk.open_tree(str(corrupt), volume=t.volume).query(100)

# Rendering: render(...).rgba is the CLI's PNG decoded (PIL), byte for byte, for the same scene;
# depth is the CLI's PFM; a Session renders what fresh renders do; frames save and show as PNG.
import io
import threading
import time

import numpy as np
import pytest
from PIL import Image

import matryoshka as mk
from conftest import shared_file


def read_pfm(path):
    with open(path, "rb") as f:
        assert f.readline().strip() == b"Pf"
        width, height = map(int, f.readline().split())
        scale = float(f.readline())
        data = np.frombuffer(f.read(), "<f4" if scale < 0 else ">f4").reshape(height, width)
    return data[::-1]  # PFM rows run bottom to top


@pytest.fixture(scope="module")
def torus(tmp_path_factory):
    d = tmp_path_factory.mktemp("torus")
    mk.generate(str(d / "torus.vol"), "torus", dims=(48, 40, 36), brick=16)
    mk.preprocess(str(d / "torus.vol"), str(d / "torus.tree"))
    return d


SCENES = [
    (dict(surfaces=[128], size=96), ["--iso", "128", "--size", "96"]),
    (dict(surfaces=[60, 200], view=(110, -20), width=120, height=80),
     ["--iso", "60", "--iso", "200", "--view", "110,-20", "--width", "120", "--height", "80"]),
    (dict(surfaces=[(60, (0.3, 0.5, 0.9), 0.3), (160, (0.9, 0.8, 0.6), 1.0)], size=100, zoom=1.7,
          background=(1, 1, 1, 0.5), method="linear"),
     ["--iso", "60:0.3,0.5,0.9,0.3", "--iso", "160:0.9,0.8,0.6,1", "--size", "100", "--zoom", "1.7",
      "--background", "1,1,1,0.5", "--method", "linear"]),
    (dict(surfaces=[100], size=64, renderer="raycast", shading=False),
     ["--iso", "100", "--size", "64", "--renderer", "raycast", "--no-shading"]),
]


@pytest.mark.parametrize("index", range(len(SCENES)))
def test_rgba_is_the_cli_png(torus, cli, index):
    kwargs, flags = SCENES[index]
    v = mk.open_volume(str(torus / "torus.vol"))
    t = mk.open_tree(str(torus / "torus.tree"))
    f = mk.render(v, t, **kwargs)
    png, pfm = torus / f"cli{index}.png", torus / f"cli{index}.pfm"
    report = cli("render", torus / "torus.vol", *flags, "-o", png, "--depth", pfm, "--json")
    expected = np.asarray(Image.open(png).convert("RGBA"))
    assert f.rgba.dtype == np.uint8 and f.rgba.shape == expected.shape
    np.testing.assert_array_equal(f.rgba, expected)
    assert f.depth.dtype == np.float64 and f.depth.shape == expected.shape[:2]
    np.testing.assert_array_equal(f.depth.astype(np.float32), read_pfm(pfm))
    import json
    cli_stats = json.loads(report.stdout)
    assert set(f.stats) == set(cli_stats)
    for key in ["active_cells", "active_cells_per_surface", "width", "height", "renderer", "camera"]:
        assert f.stats[key] == cli_stats[key], key
    assert np.isfinite(f.depth).any() and np.isinf(f.depth).any()


def test_session_renders_what_fresh_renders_do(torus):
    v = mk.open_volume(str(torus / "torus.vol"))
    t = mk.open_tree(str(torus / "torus.tree"))
    s = mk.Session(v, t)
    scenes = [dict(surfaces=[128], size=72), dict(surfaces=[128], size=72, view=(200, 10)),
              dict(surfaces=[(128, (0.2, 0.9, 0.2), 0.5)], size=72), dict(surfaces=[40, 220], size=72, zoom=2),
              dict(surfaces=[128], size=72, renderer="reference")]
    for kwargs in scenes:
        np.testing.assert_array_equal(s.render(**kwargs).rgba, mk.render(v, t, **kwargs).rgba, err_msg=str(kwargs))


def test_frames_save_and_show_as_png(torus, tmp_path):
    f = mk.render(str(torus / "torus.vol"), surfaces=128, size=50)  # paths work too; tree beside the volume
    f.save(str(tmp_path / "f.png"))
    data = (tmp_path / "f.png").read_bytes()
    assert f._repr_png_() == data
    np.testing.assert_array_equal(np.asarray(Image.open(io.BytesIO(data)).convert("RGBA")), f.rgba)
    assert (f.width, f.height) == (50, 50)


def test_bad_render_arguments(torus, tmp_path):
    v = mk.open_volume(str(torus / "torus.vol"))
    with pytest.raises(ValueError, match="at least one"):
        mk.render(v, surfaces=[])
    with pytest.raises(ValueError, match="renderer"):
        mk.render(v, surfaces=[1], renderer="opengl")
    with pytest.raises(ValueError, match="method"):
        mk.render(v, surfaces=[1], method="guess")
    with pytest.raises(TypeError):
        mk.render(v, surfaces=[1], colour=(1, 0, 0))
    with pytest.raises(TypeError, match="number"):
        mk.render(v, surfaces=["high"])
    with pytest.raises(ValueError, match="colour"):
        mk.render(v, surfaces=[(1, (2, 0, 0), 1)])
    with pytest.raises(ValueError, match="view"):
        mk.render(v, surfaces=[1], view=(1, 2, 3))
    with pytest.raises(mk.Error, match="image"):
        mk.render(v, surfaces=[1], size=0)
    mk.write_volume(str(tmp_path / "lonely.vol"), np.zeros((3, 3, 3), np.uint8))
    with pytest.raises(mk.Error, match="no tree file; build one with 'matryoshka preprocess"):
        mk.render(mk.open_volume(str(tmp_path / "lonely.vol")), surfaces=[1])


def test_long_calls_release_the_gil(torus):
    """A thread keeps running Python while another renders."""
    v = mk.open_volume(str(torus / "torus.vol"))
    t = mk.open_tree(str(torus / "torus.tree"))
    s = mk.Session(v, t)
    size = 400
    while True:  # calls long enough to hold many ticks, however fast the machine
        # Timed on the second call at a size: the first at a new size also allocates and faults
        # in its image, which made a 4 ms render look like 10 ms and the calls below too short.
        s.render(surfaces=[128], size=size, threads=1)
        t0 = time.perf_counter()
        s.render(surfaces=[128], size=size, threads=1)
        if time.perf_counter() - t0 > 0.01 or size >= 3200:
            break
        size *= 2
    ticks = []
    calls = []
    done = threading.Event()

    def tick():
        while not done.is_set():
            ticks.append(time.perf_counter())
            time.sleep(0.001)

    worker = threading.Thread(target=tick)
    worker.start()
    try:
        start = time.perf_counter()
        while time.perf_counter() - start < 0.5 or len(calls) < 5:
            t0 = time.perf_counter()
            s.render(surfaces=[128], size=size, threads=1)
            calls.append((t0, time.perf_counter()))
    finally:
        done.set()
        worker.join()
    # Only ticks taken while a call runs count. Were the GIL held through a render, the ticker could
    # tick only between calls (at most one slips in between t0 and the call): checked by building
    # the module without the release, which gives inside == len(calls). Counting all ticks against
    # the calls, as before, failed on a fast machine where a render took 5 ticks.
    # With the GIL released it ticks every ~1 ms throughout each call of 10 ms or more.
    inside = sum(1 for x in ticks if any(a < x < b for a, b in calls))
    in_call = sum(b - a for a, b in calls)
    assert in_call / len(calls) > 0.005, "each call must be long enough to tell"
    assert inside > 3 * len(calls), (inside, len(calls), in_call)


def test_aneurism_matches_the_cli(tmp_path, cli):
    nhdr = shared_file("aneurism/aneurism.nhdr")
    mk.import_file(str(nhdr), str(tmp_path / "an.vol"))
    mk.preprocess(str(tmp_path / "an.vol"), str(tmp_path / "an.tree"))
    v, t = mk.open_volume(str(tmp_path / "an.vol")), mk.open_tree(str(tmp_path / "an.tree"))
    f = mk.Session(v, t).render(surfaces=[(56, (0.9, 0.8, 0.6), 1.0), (120, (0.3, 0.5, 0.9), 0.3)], view=(30, 25), size=256)
    cli("render", tmp_path / "an.vol", "--iso", "56:0.9,0.8,0.6,1", "--iso", "120:0.3,0.5,0.9,0.3", "--view", "30,25",
        "--size", 256, "-o", tmp_path / "an.png")
    np.testing.assert_array_equal(f.rgba, np.asarray(Image.open(tmp_path / "an.png").convert("RGBA")))
    assert f.stats["active_cells_per_surface"][0] == t.count(56)

# %% [markdown]
# # Matryoshka from Python
#
# Run top to bottom as a script (`PYTHONPATH=build/python python3 examples/notebook.py`) or open
# it as a notebook (the `# %%` cells are Jupytext/VS Code cells). Files go to
# $MATRYOSHKA_EXAMPLE_DIR (default: a fresh temporary folder). The second half uses the aneurism
# from ../shared/data when it is there.

# %%
import os
import pathlib
import tempfile
import time

import numpy as np

import matryoshka as mk

work = pathlib.Path(os.environ.get("MATRYOSHKA_EXAMPLE_DIR") or tempfile.mkdtemp(prefix="matryoshka-"))
quick = os.environ.get("MATRYOSHKA_EXAMPLE_QUICK") == "1"  # the test suite runs a smaller version
print("working in", work)

# %% [markdown]
# ## A volume from numpy
# Arrays are indexed `[z, y, x]`. This one is a field of two blobs, as float32.

# %%
n = 48 if quick else 128
z, y, x = np.mgrid[0:n, 0:n, 0:n].astype(np.float32) / (n - 1)
field = np.exp(-((x - 0.35) ** 2 + (y - 0.5) ** 2 + (z - 0.5) ** 2) * 18) + \
        0.8 * np.exp(-((x - 0.7) ** 2 + (y - 0.45) ** 2 + (z - 0.55) ** 2) * 30)
mk.write_volume(str(work / "blobs.vol"), field.astype(np.float32), spacing=(1, 1, 1), encoding="zstd")
v = mk.open_volume(str(work / "blobs.vol"))
print(v, "min", v.min, "max", v.max, "mean", round(v.mean, 4))
print("a slice crossing bricks:", v[n // 2, 10:14, 30:34].round(3))

# %% [markdown]
# ## Larger than RAM: write from slabs
# `write_volume` takes an iterable of `[z, y, x]` slabs; only one slab (plus one brick row of
# slices inside the writer) is in memory at a time.

# %%
side = 64 if quick else 256


def slabs(depth=16):
    for z0 in range(0, side, depth):
        zz, yy, xx = np.mgrid[z0:min(z0 + depth, side), 0:side, 0:side]
        r = np.sqrt((xx - side / 2) ** 2 + (yy - side / 2) ** 2 + (zz - side / 2) ** 2)
        yield np.clip(255 - r * 4, 0, 255).astype(np.uint8)


mk.write_volume(str(work / "ball.vol"), slabs(), dims=(side, side, side), dtype="u8",
                progress=lambda label, done, total: None)
ball = mk.open_volume(str(work / "ball.vol"))
print(ball, "voxels read for one slice:", ball[side // 2].size, "bytes of bricks touched:", ball.bytes_touched)

# %% [markdown]
# ## Trees and active cells

# %%
mk.preprocess(str(work / "blobs.vol"), str(work / "blobs.tree"), tree="ordered")
t = mk.open_tree(str(work / "blobs.tree"))
print(t, "bytes per cell", round(t.bytes_per_cell, 3), "isovalues", t.isovalue_range)
cells = t.query(0.5)
print(len(cells), "active cells at 0.5; first:", cells[:3].tolist())

# %% [markdown]
# ## Render
# `rgba` is what `matryoshka render` writes to its PNG; a Jupyter cell shows the frame itself.

# %%
f = mk.render(v, t, surfaces=[(0.5, (0.9, 0.8, 0.6), 1.0), (0.2, (0.3, 0.5, 0.9), 0.3)], view=(30, 25),
              size=128 if quick else 512)
f.save(str(work / "blobs.png"))
print("frame", f.rgba.shape, "hit pixels", int(np.isfinite(f.depth).sum()), "seconds", round(f.stats["seconds_per_frame"], 4))
f  # noqa: B018  (displayed in a notebook)

# %% [markdown]
# ## An orbit in one session: the layers are built once

# %%
s = mk.Session(v, t)
for k, azimuth in enumerate(range(0, 360, 90 if quick else 30)):
    frame = s.render(surfaces=[0.5], view=(azimuth, 20), size=96 if quick else 384)
    frame.save(str(work / f"orbit-{k:02d}.png"))
print("orbit written to", work)

# %% [markdown]
# ## The aneurism (when ../shared/data is there)

# %%
shared = pathlib.Path(os.environ.get("MATRYOSHKA_SHARED_DATA", pathlib.Path(__file__).resolve().parent.parent.parent / "shared" / "data"))
nhdr = shared / "aneurism" / "aneurism.nhdr"
if nhdr.exists() and not quick:
    mk.import_file(str(nhdr), str(work / "aneurism.vol"))
    mk.preprocess(str(work / "aneurism.vol"), str(work / "aneurism.tree"), tree="ordered")
    av, at = mk.open_volume(str(work / "aneurism.vol")), mk.open_tree(str(work / "aneurism.tree"))
    print(av, "active cells at 56:", at.count(56))
    s = mk.Session(av, at)
    s.render(surfaces=[56], size=512)
    start = time.perf_counter()
    an = s.render(surfaces=[(56, (0.9, 0.8, 0.6), 1.0), (120, (0.3, 0.5, 0.9), 0.3)], view=(30, 25), size=512)
    print("aneurism frame in", round(time.perf_counter() - start, 4), "s")
    an.save(str(work / "aneurism.png"))
else:
    print("aneurism skipped (shared data absent or quick run)")

#!/usr/bin/env python3
"""Benchmarks of the Python module against its targets (issue 12), each with its baseline measured
in the same run; prints a table and writes JSON.

  PYTHONPATH=build/python python3 python/benchmarks.py --work /tmp/mk-bench --json python-bench.json

1. render: Session.render of aneurism q=56 at 512x512 (wall time of the Python call, median over
   the frames of an 8-view orbit, 3 rounds) against `matryoshka render --orbit 8 --json`'s
   seconds_per_frame for the same views (target: <= 1.1x).
2. write: writing a 1024^3 u8 volume from slabs inside a 256 MiB memory cgroup (target: fits;
   peak reported by the cgroup) — src/core/memory_cap via mk._run_with_memory_cap.
3. region: v[...] of a 100^3 region of that volume under the same cap after dropping its pages
   from the page cache: bricks and bytes the library served against the bricks the region meets
   (counted here), the bytes the child read from storage (/proc/<pid>/io read_bytes), and the
   file's pages resident afterwards (mincore), against the 1 GiB file.
"""
import argparse
import json
import os
import pathlib
import statistics
import subprocess
import sys
import time

import matryoshka as mk

SIDE = 1024
CAP = 256 << 20


def cli_path():
    return os.environ.get("MATRYOSHKA_CLI") or str(pathlib.Path(mk.__file__).resolve().parent.parent / "matryoshka")


def bench_render(work, shared, rounds):
    nhdr = pathlib.Path(shared) / "aneurism" / "aneurism.nhdr"
    if not nhdr.exists():
        return {"skipped": "aneurism absent"}
    vol, tree = work / "aneurism.vol", work / "aneurism.tree"
    if not tree.exists():
        mk.import_file(str(nhdr), str(vol))
        mk.preprocess(str(vol), str(tree))
    s = mk.Session(mk.open_volume(str(vol)), mk.open_tree(str(tree)))
    views = [(30 + 360.0 * k / 8, 25) for k in range(8)]
    cli_medians, py_medians, py_render_only, overheads = [], [], [], []
    for _ in range(rounds):
        out = subprocess.run([cli_path(), "render", str(vol), "--iso", "56", "--size", "512", "--view", "30,25",
                              "--orbit", "8", "--json", "-o", str(work / "cli.png")],
                             capture_output=True, text=True, check=True)
        cli_medians.append(json.loads(out.stdout)["seconds_per_frame"])
        s.render(surfaces=[56], view=views[0], size=512)  # layers built, buffers warm (the CLI's first frame is timed too)
        wall, inner = [], []
        for view in views:
            start = time.perf_counter()
            f = s.render(surfaces=[56], view=view, size=512)
            wall.append(time.perf_counter() - start)
            inner.append(f.stats["seconds_per_frame"])
        py_medians.append(statistics.median(wall))
        py_render_only.append(statistics.median(inner))
        overheads.append(statistics.median(w - i for w, i in zip(wall, inner)))
    cli = statistics.median(cli_medians)
    py = statistics.median(py_medians)
    return {"cli_seconds_per_frame": cli, "session_render_seconds": py,
            "session_library_seconds_per_frame": statistics.median(py_render_only), "ratio": py / cli,
            "python_overhead_seconds": statistics.median(overheads),
            "cli_rounds": cli_medians, "session_rounds": py_medians,
            "round_ratios": [p / c for p, c in zip(py_medians, cli_medians)],
            "target_ratio": 1.1, "met": py / cli <= 1.1, "rounds": rounds}


WRITER = r"""
import sys, numpy as np, matryoshka as mk
side = int(sys.argv[2])
x = (np.arange(side, dtype=np.float32) - side / 2) ** 2
def slabs(depth=16):
    for z0 in range(0, side, depth):
        slab = np.empty((min(depth, side - z0), side, side), np.uint8)
        for k in range(slab.shape[0]):
            r = np.sqrt(x[None, :] + x[:, None] + (z0 + k - side / 2) ** 2)
            slab[k] = np.clip(255 - r * (255 / (side / 2)), 0, 255)
        yield slab
mk.write_volume(sys.argv[1], slabs(), dims=(side, side, side), dtype="u8")
"""

READER = r"""
import ctypes, ctypes.util, json, mmap, os, sys, matryoshka as mk
path = sys.argv[1]
z0, z1, y0, y1, x0, x1 = map(int, sys.argv[2:8])
v = mk.open_volume(path)
if sys.argv[8] != "normal":
    v.advise(sys.argv[8])
region = v[z0:z1, y0:y1, x0:x1]
libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
libc.mmap.restype = ctypes.c_void_p
libc.mmap.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int, ctypes.c_int, ctypes.c_int, ctypes.c_long]
libc.mincore.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.POINTER(ctypes.c_ubyte)]
size = os.path.getsize(path)
fd = os.open(path, os.O_RDONLY)
base = libc.mmap(None, size, mmap.PROT_READ, mmap.MAP_SHARED, fd, 0)  # a fresh map: mincore sees the page cache
pages = (size + mmap.PAGESIZE - 1) // mmap.PAGESIZE
vec = (ctypes.c_ubyte * pages)()
if libc.mincore(ctypes.c_void_p(base), ctypes.c_size_t(size), vec) != 0:
    raise OSError(ctypes.get_errno(), "mincore")
resident = sum(b & 1 for b in bytes(vec)) * mmap.PAGESIZE
print(json.dumps({"shape": list(region.shape), "checksum": int(region.sum(dtype="uint64")),
                  "bricks_touched": v.bricks_touched, "bytes_touched": v.bytes_touched,
                  "resident_bytes": resident, "file_bytes": size}))
"""


def bench_write_and_region(work, side):
    vol = work / f"ball{side}.vol"
    result = {}
    available, why = mk._memory_cap_available()
    if not available:
        return {"skipped": "no memory cgroup: " + why}
    if vol.exists():
        vol.unlink()
    run = mk._run_with_memory_cap([sys.executable, "-c", WRITER, str(vol), str(side)], CAP,
                                  stderr=str(work / "writer.err"))
    result["write"] = {"limit_bytes": CAP, "peak_bytes": run["peak_bytes"], "seconds": run["seconds"],
                       "peak_resident_bytes": run["peak_resident_bytes"], "limit_hits": run["limit_hits"],
                       "exit_code": run["exit_code"], "oom_killed": run["oom_killed"],
                       "file_bytes": vol.stat().st_size if vol.exists() else 0,
                       "met": run["exit_code"] == 0 and not run["oom_killed"] and run["peak_bytes"] <= CAP}
    if run["exit_code"] != 0:
        return result
    box = (500, 600, 300, 400, 200, 300)  # z0 z1 y0 y1 x0 x1, crossing brick borders on every axis
    v = mk.open_volume(str(vol))
    edge = v.brick

    def bricks(lo, hi, n):
        last = (n - 2) // edge
        return len({min(i // edge, last) for i in range(lo, hi)})

    expected = bricks(box[4], box[5], side) * bricks(box[2], box[3], side) * bricks(box[0], box[1], side)
    brick_bytes = (edge + 1) ** 3
    # Independent answer for the values: the writer's formula, recomputed here for the region.
    import numpy as np
    x = (np.arange(side, dtype=np.float32) - side / 2) ** 2
    want = 0
    for z in range(box[0], box[1]):
        r = np.sqrt(x[None, :] + x[:, None] + (z - side / 2) ** 2)
        want += int(np.clip(255 - r * (255 / (side / 2)), 0, 255).astype(np.uint8)[box[2]:box[3], box[4]:box[5]].sum(dtype=np.uint64))
    for advice in ("normal", "random"):
        mk._drop_page_cache(str(vol))
        out = work / "reader.out"
        run = mk._run_with_memory_cap([sys.executable, "-c", READER, str(vol), *map(str, box), advice], CAP,
                                      stdout=str(out), stderr=str(work / "reader.err"))
        child = json.loads(out.read_text()) if run["exit_code"] == 0 else {}
        result["region_" + advice] = {
            "box_zyx": box, "advice": advice, "exit_code": run["exit_code"], "peak_bytes": run["peak_bytes"],
            "values_match": child.get("checksum") == want,
            "bricks_touched": child.get("bricks_touched"), "bricks_expected": expected,
            "bytes_touched": child.get("bytes_touched"), "bytes_expected": expected * brick_bytes,
            "storage_read_bytes": run["read_bytes"], "resident_bytes": child.get("resident_bytes"),
            "file_bytes": child.get("file_bytes"),
            "met": child.get("bricks_touched") == expected and child.get("checksum") == want}
    return result


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--work", default="/tmp/matryoshka-python-bench", help="folder for the volumes (about 1 GiB)")
    p.add_argument("--shared", default=str(pathlib.Path(__file__).resolve().parent.parent.parent / "shared" / "data"))
    p.add_argument("--side", type=int, default=SIDE)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--json", help="write the results here")
    p.add_argument("--skip", action="append", default=[], choices=["render", "write"])
    a = p.parse_args()
    work = pathlib.Path(a.work)
    work.mkdir(parents=True, exist_ok=True)
    results = {}
    if "render" not in a.skip:
        results["render"] = bench_render(work, a.shared, a.rounds)
    if "write" not in a.skip:
        results.update(bench_write_and_region(work, a.side))
    r = results.get("render", {})
    if "ratio" in r:
        print(f"{'render aneurism q=56 512^2':40s} CLI {r['cli_seconds_per_frame'] * 1e3:7.2f} ms/frame   "
              f"Session.render {r['session_render_seconds'] * 1e3:7.2f} ms   ratio {r['ratio']:.3f} (target <= 1.1)   "
              f"call overhead beyond the library's frame time {r['python_overhead_seconds'] * 1e3:.2f} ms")
    w = results.get("write", {})
    if w:
        print(f"{'write %d^3 from slabs, 256 MiB cap' % a.side:40s} cgroup peak {w['peak_bytes'] / 2**20:7.1f} MiB "
              f"(page cache included; RSS {w['peak_resident_bytes'] / 2**20:.1f} MiB)   "
              f"{w['seconds']:.1f} s   exit {w['exit_code']}   {'met' if w['met'] else 'NOT met'}")
    for advice in ("normal", "random"):
        g = results.get("region_" + advice, {})
        if g:
            print(f"{'v[500:600, 300:400, 200:300], advice ' + advice:40s} bricks {g['bricks_touched']} (expected {g['bricks_expected']})"
                  f"   served {g['bytes_touched'] / 2**20:.2f} MiB   storage read {g['storage_read_bytes'] / 2**20:.2f} MiB"
                  f"   resident {g['resident_bytes'] / 2**20:.2f} MiB of {g['file_bytes'] / 2**30:.2f} GiB"
                  f"   peak {g['peak_bytes'] / 2**20:.1f} MiB   values {'match' if g['values_match'] else 'DIFFER'}")
    for k, v in results.items():
        if "skipped" in v:
            print(f"{k}: skipped ({v['skipped']})")
    if a.json:
        pathlib.Path(a.json).write_text(json.dumps(results, indent=2) + "\n")
    return 0 if all(v.get("met", True) for v in results.values()) else 1


if __name__ == "__main__":
    sys.exit(main())

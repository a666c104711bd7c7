"""Writes the off-centre test volume of docs/distributed.md (load balance of matryoshka-mpi):
a u8 sphere off the centre, and a corner of the box filled with a fine wavy pattern around the
same isovalue, so that the active cells of isovalue 128 crowd into one corner and a k-d split
balanced on cells is poor. Streamed slab by slab through the matryoshka module.

Usage: PYTHONPATH=build/python python3 scripts/mpi-offcentre-volume.py OUT.vol [EDGE [BRICK]]"""
import sys

import numpy as np

import matryoshka as mk


def slabs(n, depth=16):
    y, x = np.mgrid[0:n, 0:n].astype(np.float64)
    c = 0.3 * n  # the sphere's centre on every axis; its 128 surface has radius n/8
    corner = 0.35 * n
    for z0 in range(0, n, depth):
        z = np.arange(z0, min(n, z0 + depth), dtype=np.float64)[:, None, None]
        r = np.sqrt((x - c) ** 2 + (y - c) ** 2 + (z - c) ** 2)
        sphere = 255.0 * np.clip(1.0 - r / (0.25 * n), 0.0, 1.0)
        waves = 110.0 + 60.0 * np.sin(0.5 * x) * np.sin(0.45 * y) * np.sin(0.4 * z)
        inside = (x < corner) & (y < corner) & (z < corner)
        yield np.where(inside, np.maximum(sphere, waves), sphere).astype(np.uint8)


def main():
    if len(sys.argv) < 2 or sys.argv[1] in ("-h", "--help"):
        print(__doc__)
        return 0 if len(sys.argv) >= 2 else 2
    n = int(sys.argv[2]) if len(sys.argv) > 2 else 256
    brick = int(sys.argv[3]) if len(sys.argv) > 3 else 32
    mk.write_volume(sys.argv[1], slabs(n), dims=(n, n, n), dtype="u8", brick=brick)
    print(f"wrote {sys.argv[1]}: {n}^3 u8 in {brick}^3 bricks, off-centre sphere and a wavy corner")
    return 0


if __name__ == "__main__":
    sys.exit(main())

#!/usr/bin/env bash
# Regenerates the committed seed corpora in fuzz/corpus/<target>/ (small valid inputs of each
# reader, written by our writers or by the third-party library itself). Usage:
#   fuzz/make-corpus.sh RELEASE_BUILD_DIR FUZZ_BUILD_DIR
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
cli="$1/matryoshka"
fuzz="$2"
c="$here/corpus"
rm -rf "$c" && mkdir -p "$c"/{volume,tree,nrrd,voreen,scene,cli,vdb,hdf5,view}
t="$(mktemp -d)" && trap 'rm -rf "$t"' EXIT

# Volumes: every type, raw and zstd, one brick and several, a one-voxel volume.
"$cli" generate sphere --dims 9 8 7 --brick 8 -o "$c/volume/u8-raw.vol" 2>/dev/null
"$cli" generate sphere --dims 9 8 7 --brick 4 --encoding zstd -o "$c/volume/u8-zstd-8bricks.vol" 2>/dev/null
"$cli" generate noise --dims 5 6 7 --brick 8 --type f32 --encoding zstd -o "$c/volume/f32-zstd.vol" 2>/dev/null
"$cli" generate torus --dims 4 4 4 --brick 2 --type i16 --encoding zstd -o "$c/volume/i16-zstd-27bricks.vol" 2>/dev/null
"$cli" generate marschner-lobb --dims 3 2 9 --brick 16 --type u16 -o "$c/volume/u16-raw.vol" 2>/dev/null
"$cli" generate sphere --dims 1 1 1 --brick 2 --type f64 -o "$c/volume/f64-one-voxel.vol" 2>/dev/null

# Trees: the four variants of the volume fuzz_tree generates itself (noise 9x8x7, brick 4).
"$cli" generate noise --dims 9 8 7 --brick 4 -o "$t/tree-fuzz.vol" 2>/dev/null
for v in normal grouped ordered; do "$cli" preprocess "$t/tree-fuzz.vol" -o "$c/tree/$v.tree" --tree $v 2>/dev/null; done
"$cli" preprocess "$t/tree-fuzz.vol" -o "$c/tree/compact.tree" --tree compact --metacell 4 2>/dev/null
"$cli" preprocess "$t/tree-fuzz.vol" -o "$c/tree/ordered-range.tree" --tree ordered --range 100 140 2>/dev/null

# NRRD headers: attached raw and gzip data, a detached data file (data.raw, which the target provides).
printf 'NRRD0004\ntype: uchar\ndimension: 3\nsizes: 4 3 2\nencoding: raw\nspacings: 1 1 2.5\n\n%s' "ABCDEFGHIJKLMNOPQRSTUVWX" > "$c/nrrd/attached.nrrd"
{ printf 'NRRD0005\n# comment\ntype: short\ndimension: 3\nsizes: 2 2 2\nendian: big\nencoding: gzip\nspace directions: (1,0,0) (0,2,0) (0,0,3)\nspace origin: (1,2,3)\n\n'; printf '\x00\x01\x00\x02\x00\x03\x00\x04\x00\x05\x00\x06\x00\x07\x00\x08' | gzip -c; } > "$c/nrrd/gzip-big-endian.nrrd"
printf 'NRRD0004\ntype: float\ndimension: 3\nsizes: 8 4 2\nencoding: raw\nendian: little\ndata file: data.raw\n' > "$c/nrrd/detached.nhdr"

# Voreen .dat headers naming data.raw.
printf 'ObjectFileName: data.raw\nResolution: 16 8 4\nSliceThickness: 1 1 2\nFormat: UCHAR\n' > "$c/voreen/uchar.dat"
printf 'ObjectFileName: data.raw\nResolution: 4 4 4\nSliceThickness: 0.5 0.5 0.5\nFormat: USHORT\n' > "$c/voreen/ushort.dat"

# Viewer messages (WebSocket text, as the page sends them) and a bare state (/frame.png?state=).
printf '%s' '{"type":"state","seq":7,"interactive":true,"state":{"azimuth":120.5,"elevation":-30,"zoom":2.5,"width":640,"height":360,"method":"exact"}}' > "$c/view/drag.json"
printf '%s' '{"type":"state","seq":8,"state":{"surfaces":[{"isovalue":56,"color":[1,0.5,0.25],"opacity":0.3},{"isovalue":120,"opacity":1}],"method":"march"}}' > "$c/view/surfaces.json"
printf '%s' '{"azimuth":-400,"elevation":90,"zoom":0.001,"frame":3,"surfaces":[{"isovalue":-1e300}]}' > "$c/view/state.json"

# Scenes.
cat > "$c/scene/full.json" <<'JSON'
{ "volume": "a.vol", "tree": "a.tree",
  "surfaces": [ {"isovalue": 40, "color": [0.3, 0.5, 0.9], "opacity": 0.3},
                {"isovalue": 120, "color": [0.9, 0.7, 0.5], "opacity": 1} ],
  "camera": {"azimuth": 30, "elevation": 25, "up": [0, 0, 1], "zoom": 1},
  "image": {"width": 512, "height": 512},
  "light": {"ambient": 0.15, "diffuse": 0.75, "specular": 0.25, "shininess": 40},
  "background": [0.08, 0.08, 0.1, 1] }
JSON
printf '{"volume": "v.vol", "surfaces": [{"isovalue": 1}], "camera": {"direction": [1, 1, 1]}}' > "$c/scene/minimal.json"

# CLI argument lists, NUL-separated.
args() { local name="$1"; shift; printf '%s\0' "$@" > "$c/cli/$name"; }
args render render a.vol --iso 40:0.3,0.5,0.9,0.3 --iso 120 --view 30,25 --size 512 --orbit 8 --json -o an.png --depth an.pfm
args import-raw import in.raw --format raw --dims 4 4 4 --type u16 --endian big --spacing 1 1 2 -o out.vol
args import-vdb import in.vdb --grid density --bbox 0 0 0 9 9 9 --range 0 1 --type u8 --force -o out.vol
args preprocess preprocess a.vol -o a.tree --tree compact --metacell 8 --memory 1000000 --range 1 2
args query query a.tree --volume a.vol --isovalue 56 --json
args generate generate noise --dims 256 256 256 -o noise.vol --brick 16 --encoding zstd
args bench bench trees a.vol --json t.json
args info info a.vol --json

# VDB and HDF5: tiny files written by OpenVDB and libhdf5 themselves.
[[ -x "$fuzz/fuzz_vdb" ]] && MATRYOSHKA_FUZZ_WRITE_SEEDS="$c/vdb" "$fuzz/fuzz_vdb"
[[ -x "$fuzz/fuzz_hdf5" ]] && MATRYOSHKA_FUZZ_WRITE_SEEDS="$c/hdf5" "$fuzz/fuzz_hdf5"
du -sh "$c"/* | sed 's|'"$c"'/||'

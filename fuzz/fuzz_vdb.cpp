// Fuzz target: the OpenVDB importer (src/import/openvdb_import.cpp) on the fuzzed file.
// MATRYOSHKA_FUZZ_WRITE_SEEDS=DIR writes the seed corpus (tiny grids, written by OpenVDB) and exits.
#include <openvdb/openvdb.h>

#include <cstdlib>

#include "fuzz_import.h"

namespace {
void write_seeds(const std::string& dir) {
  openvdb::initialize();
  auto write = [&](const std::string& name, openvdb::GridPtrVec grids) {
    openvdb::io::File file(dir + "/" + name);
    file.setCompression(name.find("raw") != std::string::npos ? openvdb::io::COMPRESS_NONE : openvdb::io::COMPRESS_ZIP);
    file.write(grids);
    file.close();
  };
  auto f = openvdb::FloatGrid::create(0.0f);
  f->setName("density");
  for (int i = 0; i < 6; ++i) f->tree().setValue(openvdb::Coord(i, i / 2, 1), float(i));
  write("float-raw.vdb", {f});
  write("float-zip.vdb", {f->deepCopy()});
  auto d = openvdb::DoubleGrid::create(-1.0);
  d->setName("phi");
  d->tree().setValue(openvdb::Coord(-3, 2, 5), 2.5);
  d->setTransform(openvdb::math::Transform::createLinearTransform(0.5));
  auto v = openvdb::Vec3SGrid::create();
  v->setName("velocity");
  v->tree().setValue(openvdb::Coord(1, 1, 1), openvdb::Vec3s(1, 2, 3));
  write("two-grids.vdb", {d, v});
  auto i = openvdb::Int32Grid::create(7);
  i->setName("labels");
  i->tree().fill(openvdb::CoordBBox(openvdb::Coord(0), openvdb::Coord(9)), 3, true);
  write("int-tile.vdb", {i});
}
}  // namespace

extern "C" int LLVMFuzzerInitialize(int*, char***) {
  if (const char* dir = std::getenv("MATRYOSHKA_FUZZ_WRITE_SEEDS")) {
    write_seeds(dir);
    std::exit(0);
  }
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  return matryoshka::fuzz::import_one(data, size, matryoshka::ImportFormat::vdb, ".vdb");
}

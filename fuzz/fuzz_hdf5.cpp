// Fuzz target: the HDF5 importer (src/import/hdf5_import.cpp) on the fuzzed file.
// MATRYOSHKA_FUZZ_WRITE_SEEDS=DIR writes the seed corpus (tiny datasets, written by libhdf5) and exits.
#include <hdf5.h>

#include <cstdlib>
#include <vector>

#include "fuzz_import.h"

namespace {
void write_dataset(const std::string& path, hid_t file_type, hid_t memory_type, std::vector<hsize_t> shape,
                   const void* data, bool chunked_gzip, bool attribute) {
  const hid_t file = H5Fcreate(path.c_str(), H5F_ACC_TRUNC, H5P_DEFAULT, H5P_DEFAULT);
  const hid_t space = H5Screate_simple(int(shape.size()), shape.data(), nullptr);
  const hid_t dcpl = H5Pcreate(H5P_DATASET_CREATE);
  if (chunked_gzip) {
    std::vector<hsize_t> chunks(shape.size(), 2);
    H5Pset_chunk(dcpl, int(chunks.size()), chunks.data());
    H5Pset_deflate(dcpl, 4);
  }
  const hid_t d = H5Dcreate2(file, "/volume", file_type, space, H5P_DEFAULT, dcpl, H5P_DEFAULT);
  H5Dwrite(d, memory_type, H5S_ALL, H5S_ALL, H5P_DEFAULT, data);
  if (attribute) {
    const hsize_t three = 3;
    const double spacing[3] = {1.5, 1, 0.5};
    const hid_t as = H5Screate_simple(1, &three, nullptr);
    const hid_t a = H5Acreate2(d, "element_size_um", H5T_IEEE_F64LE, as, H5P_DEFAULT, H5P_DEFAULT);
    H5Awrite(a, H5T_NATIVE_DOUBLE, spacing);
    H5Aclose(a);
    H5Sclose(as);
  }
  H5Dclose(d);
  H5Pclose(dcpl);
  H5Sclose(space);
  H5Fclose(file);
}

void write_seeds(const std::string& dir) {
  std::vector<float> f(4 * 3 * 5);
  for (size_t i = 0; i < f.size(); ++i) f[i] = float(i) * 0.5f;
  std::vector<uint8_t> u(6 * 6 * 6);
  for (size_t i = 0; i < u.size(); ++i) u[i] = uint8_t(i * 7);
  std::vector<int16_t> s(2 * 3 * 4 * 2);
  for (size_t i = 0; i < s.size(); ++i) s[i] = int16_t(i * 100 - 1000);
  write_dataset(dir + "/f32.h5", H5T_IEEE_F32LE, H5T_NATIVE_FLOAT, {5, 3, 4}, f.data(), false, true);
  write_dataset(dir + "/u8-gzip.h5", H5T_STD_U8LE, H5T_NATIVE_UINT8, {6, 6, 6}, u.data(), true, false);
  write_dataset(dir + "/i16-4d.h5", H5T_STD_I16BE, H5T_NATIVE_INT16, {2, 4, 3, 2}, s.data(), false, false);
}
}  // namespace

extern "C" int LLVMFuzzerInitialize(int*, char***) {
  H5Eset_auto2(H5E_DEFAULT, nullptr, nullptr);
  if (const char* dir = std::getenv("MATRYOSHKA_FUZZ_WRITE_SEEDS")) {
    write_seeds(dir);
    std::exit(0);
  }
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  return matryoshka::fuzz::import_one(data, size, matryoshka::ImportFormat::hdf5, ".h5");
}

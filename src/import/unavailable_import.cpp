// Stand-ins used when the build has no OpenVDB or HDF5: they refuse clearly instead of linking errors.
#include "core/error.h"
#include "import/import.h"

namespace matryoshka {

#ifndef MATRYOSHKA_HAVE_OPENVDB
void import_vdb(const std::string& input, const std::string&, const ImportOptions&) {
  fail(input, "this build has no OpenVDB support (rebuild with libopenvdb-dev installed)");
}
nlohmann::json describe_vdb(const std::string& path) {
  fail(path, "this build has no OpenVDB support (rebuild with libopenvdb-dev installed)");
}
bool have_vdb_support() { return false; }
#endif

#ifndef MATRYOSHKA_HAVE_HDF5
void import_hdf5(const std::string& input, const std::string&, const ImportOptions&) {
  fail(input, "this build has no HDF5 support (rebuild with libhdf5-dev installed)");
}
nlohmann::json describe_hdf5(const std::string& path) {
  fail(path, "this build has no HDF5 support (rebuild with libhdf5-dev installed)");
}
bool have_hdf5_support() { return false; }
#endif

}  // namespace matryoshka

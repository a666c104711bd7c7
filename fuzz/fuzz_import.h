// One fuzz target per importer: the input bytes are the file handed to `import` (format fixed, so
// detection cannot route a mutant elsewhere), the output goes to the scratch directory and is
// removed; outputs larger than 64 MiB are refused by the free-disk check.
#pragma once
#include <filesystem>

#include "core/error.h"
#include "fuzz_support.h"
#include "import/import.h"

namespace matryoshka::fuzz {

inline int import_one(const uint8_t* data, size_t size, ImportFormat format, const char* extension) {
  // Importers that look at the name (HDF5, OpenVDB) get a real file with the right extension.
  const std::string dir = scratch_directory();
  const std::string input = dir + "/input" + extension, output = dir + "/out.vol";
  {
    FILE* f = std::fopen(input.c_str(), "wb");
    if (!f) return 0;
    std::fwrite(data, 1, size, f);
    std::fclose(f);
  }
  ImportOptions o;
  o.format = format;
  o.memory_budget = 64ull << 20;
  try {
    import_volume(input, output, o);
  } catch (const Error&) {
  }
  std::error_code ec;
  std::filesystem::remove(output, ec);
  return 0;
}

}  // namespace matryoshka::fuzz

// Fuzz target: the voreen importer (src/import/voreen_import.cpp) on the fuzzed file.
#include "fuzz_import.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  return matryoshka::fuzz::import_one(data, size, matryoshka::ImportFormat::voreen, ".vvd");
}

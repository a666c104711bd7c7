// Fuzz target: scene JSON (src/render/scene.cpp), parsed as `render --scene` does.
#include "core/error.h"
#include "fuzz_support.h"
#include "render/scene.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  matryoshka::fuzz::MemoryFile file(data, size);
  try {
    const matryoshka::Scene scene = matryoshka::load_scene(file.path());
    (void)matryoshka::scene_to_json(scene).dump();
  } catch (const matryoshka::Error&) {
  }
  return 0;
}

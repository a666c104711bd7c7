// The built-in demo: the whole pipeline on an embedded default (a procedural volume), so a fresh
// checkout shows what the program does with one command.
#pragma once
#include <string>

#include <nlohmann/json.hpp>

namespace matryoshka {

struct DemoOptions {
  std::string output_directory = "out/demo";
  uint32_t size = 512;       // image side
  uint32_t volume_side = 160;
};

// generate -> preprocess -> query -> layers -> render; returns a report with the PNG path.
nlohmann::json run_demo(const DemoOptions& options);

}  // namespace matryoshka

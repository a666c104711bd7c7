// `matryoshka bench trees`: the paper's Table 1 for every tree variant, with brute-force baselines
// measured in the same run.
#pragma once
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

namespace matryoshka {

struct TreeBenchOptions {
  std::vector<std::string> volumes;
  int repeats = 3;           // medians over this many runs of the 256 queries
  int threads = 1;           // queries are single-threaded as in the paper; builds use `build_threads`
  int build_threads = 0;
  std::string scratch_directory = "/tmp/matryoshka-bench";
  uint32_t volume_scan_queries = 16;  // the slow volume-reading scan runs on every 16th isovalue
};

// Prints the table to stdout and returns the JSON report.
nlohmann::json run_tree_bench(const TreeBenchOptions& options);

}  // namespace matryoshka

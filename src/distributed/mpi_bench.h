// `matryoshka-mpi bench`: for each rank count, a distributed preprocess and an orbit rendered under
// mpirun, against the single-process `matryoshka render` of the same scene measured in the same run.
#pragma once
#include <cstdint>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

namespace matryoshka {

struct BenchOptions {
  std::string volume;
  std::vector<std::string> isos;
  std::vector<uint32_t> ranks;
  uint32_t size = 512, frames = 4;
  std::string tree = "ordered";
  std::string work_directory;  // default: a directory beside the volume
  std::string mpirun = "mpirun";
  std::string self;  // this program (matryoshka-mpi); `matryoshka` is looked for beside it
  // Splits compared at each rank count (preprocess --balance), and the isovalues the weighted ones
  // balance on (default: those of --iso).
  std::vector<std::string> balances{"cells", "active"};
  std::vector<double> balance_isos;
  int threads = 0;  // --threads of every render (0: all cores)
};

// Prints the table and returns the JSON report.
nlohmann::json run_mpi_bench(const BenchOptions& options);

// `bench --memory-check`: M, the single-process render's peak in a memory cgroup (heap and page
// cache, as `bench scale` measures it), then for each rank count N > 1 the distributed render with
// every rank in its own cgroup capped at M/N, its PNG and depth against the uncapped single process
// and the uncapped N-rank render, and F, a rank's peak on an empty scene. Prints a table.
nlohmann::json run_mpi_memory_check(const BenchOptions& options);

// The largest "(N bytes)" peak the capped ranks of a job printed on stderr (0: none).
uint64_t largest_rank_peak(const std::string& stderr_text);

}  // namespace matryoshka

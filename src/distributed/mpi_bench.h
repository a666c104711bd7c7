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
};

// Prints the table and returns the JSON report.
nlohmann::json run_mpi_bench(const BenchOptions& options);

}  // namespace matryoshka

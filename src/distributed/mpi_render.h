// matryoshka-mpi over MPI: the distributed preprocess (a k-d block and its tree per rank, ghost
// voxels exchanged) and the distributed render (each rank renders its block with the same
// RenderSession the CLI uses, then the partial images are composited by binary swap).
#pragma once
#include <mpi.h>

#include <string>

#include <nlohmann/json.hpp>

#include "core/error.h"
#include "distributed/balance.h"
#include "render/render_session.h"
#include "tree/tree_build.h"

namespace matryoshka {

// Thrown on every rank when any rank failed: on rank 0 what() is the failing rank's message
// ("rank R: ..."), the exit code is that rank's.
class DistributedError : public Error {
 public:
  DistributedError(const std::string& message, int exit_code, bool report) : Error(message, exit_code), report_(report) {}
  bool report() const { return report_; }  // print it (rank 0), or stay quiet (the others)

 private:
  bool report_;
};

// What the k-d split balances (distributed/balance.h): for active and ranges, over these isovalues.
struct PartitionOptions {
  BalanceMode balance = BalanceMode::cells;
  std::vector<double> isovalues;
};

// `mpirun -np N matryoshka-mpi preprocess VOLUME -o DIRECTORY`: rank 0's JSON report (others: {}).
// With BalanceMode::active the ranks first count the active cells of the bricks whose value range
// holds an isovalue (dealt round-robin between them, summed with MPI_Allreduce), then split.
nlohmann::json preprocess_distributed(MPI_Comm comm, const std::string& volume_path, const std::string& directory,
                                      TreeBuildOptions options, const PartitionOptions& partitioning = {});

struct DistributedRenderOptions {
  std::string directory;     // the partition (TREEDIR)
  bool brick_lists = false;  // report each rank's touched bricks in the JSON
};

// `mpirun -np N matryoshka-mpi render VOLUME --trees DIRECTORY ...`: rank 0 writes the job's PNG
// and depth and gets the JSON report (run_render_job's, with totals over ranks, per-rank figures
// and per-frame compositing); the other ranks get {}.
nlohmann::json render_distributed(MPI_Comm comm, RenderJob job, const DistributedRenderOptions& options);

}  // namespace matryoshka

// Running a set of queries the way users and benchmarks ask for them: the paper's "all 256
// isovalues", timed, with every active cell delivered to (and counted by) the caller.
#pragma once
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "tree/interval_tree.h"

namespace matryoshka {

// Every integer value of a u8 volume's type range (the paper's 256 queries), else `count` values
// evenly spaced over the data range.
std::vector<double> all_isovalues(const Volume& volume, uint32_t count);

// Where a tree's volume is when the user does not say: the volume file named in the tree, beside
// the tree; else TREE with ".tree" replaced by ".vol".
std::string default_volume_for_tree(const IntervalTree& tree);

struct QueryRun {
  std::vector<QueryStats> queries;
  double total_seconds = 0;
  uint64_t checksum = 0;  // of all delivered cells, so no delivery can be optimised away
  nlohmann::json to_json(const IntervalTree& tree) const;
};

QueryRun run_queries(const IntervalTree& tree, const Volume& volume, const std::vector<double>& isovalues,
                     const QueryOptions& options = {});

}  // namespace matryoshka

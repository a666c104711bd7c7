#include "tree/query_plan.h"

#include <filesystem>

#include "core/error.h"
#include "core/resource_usage.h"

namespace matryoshka {

std::vector<double> all_isovalues(const Volume& volume, uint32_t count) {
  std::vector<double> values;
  if (volume.type() == VoxelType::u8) {
    for (int v = 0; v < 256; ++v) values.push_back(v);
    return values;
  }
  const double lo = volume.header().value_min, hi = volume.header().value_max;
  if (count < 1) count = 1;
  for (uint32_t i = 0; i < count; ++i) values.push_back(count == 1 ? lo : lo + (hi - lo) * double(i) / double(count - 1));
  return values;
}

std::string default_volume_for_tree(const IntervalTree& tree) {
  const std::string& tree_path = tree.path();
  if (!tree.header().volume_name.empty()) {
    const auto beside = std::filesystem::path(tree_path).parent_path() / tree.header().volume_name;
    if (std::filesystem::exists(beside)) return beside.string();
  }
  std::filesystem::path p(tree_path);
  if (p.extension() == ".tree") {
    p.replace_extension(".vol");
    if (std::filesystem::exists(p)) return p.string();
  }
  throw Error(tree_path + ": name the volume with --volume (neither '" + tree.header().volume_name + "' nor " + p.string() +
                  " is beside the tree)", 2);
}

nlohmann::json QueryRun::to_json(const IntervalTree& tree) const {
  nlohmann::json list = nlohmann::json::array();
  for (const QueryStats& s : queries) list.push_back(s.to_json());
  return {{"tree", tree_variant_name(tree.variant())}, {"tree_path", tree.path()}, {"queries", list},
          {"total_seconds", total_seconds}};
}

QueryRun run_queries(const IntervalTree& tree, const Volume& volume, const std::vector<double>& isovalues,
                     const QueryOptions& options) {
  QueryRun run;
  uint64_t checksum = 0;
  const ActiveCellSink sink = [&](std::span<const ActiveCell> cells) { checksum += cell_checksum(cells); };
  const double start = now_seconds();
  for (double q : isovalues) run.queries.push_back(tree.query(volume, q, sink, options));
  run.total_seconds = now_seconds() - start;
  run.checksum = checksum;
  return run;
}

}  // namespace matryoshka

#include "tree/tree_info.h"

#include <cstdio>

namespace matryoshka {

nlohmann::json describe_tree(const IntervalTree& tree) {
  const TreeHeader& h = tree.header();
  nlohmann::json sections = nlohmann::json::object();
  for (int s = 0; s < kSectionCount; ++s) sections[tree_section_name(s)] = h.sections[s].bytes;
  char fingerprint[32];
  std::snprintf(fingerprint, sizeof fingerprint, "%016llx", static_cast<unsigned long long>(h.volume_fingerprint));
  const uint64_t cells = tree.cell_count();
  nlohmann::json j = {{"kind", "tree"},
          {"path", tree.path()},
          {"format_version", std::to_string(h.version_major) + "." + std::to_string(h.version_minor)},
          {"tree", tree_variant_name(h.variant)},
          {"cells", cells},
          {"records", h.record_count},
          {"bytes", tree.file_size()},
          {"bytes_per_cell", cells ? double(tree.file_size()) / double(cells) : 0.0},
          {"reference_bytes", h.ref_bytes},
          {"nodes", h.node_count},
          {"codes", h.code_mode == 0 ? "integer" : "boundaries"},
          {"dims", {h.dims[0], h.dims[1], h.dims[2]}},
          {"voxel_type", voxel_type_name(h.voxel_type)},
          {"isovalue_range", {h.range_low, h.range_high}},
          {"range_limited", (h.flags & kTreeFlagRangeLimited) != 0},
          {"volume_fingerprint", fingerprint},
          {"sections", sections}};
  if (h.variant == TreeVariant::compact) j["metacell_edge"] = h.metacell_edge;
  return j;
}

nlohmann::json describe_tree_file(const std::string& path, bool verify) {
  IntervalTree tree(path);
  if (verify) tree.verify_all();
  return describe_tree(tree);
}

}  // namespace matryoshka

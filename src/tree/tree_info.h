// What `matryoshka info TREE` reports.
#pragma once
#include <string>

#include <nlohmann/json.hpp>

#include "tree/interval_tree.h"

namespace matryoshka {

// tree (variant), cells, records, bytes, bytes_per_cell, nodes, sections, volume identity ...
nlohmann::json describe_tree(const IntervalTree& tree);
nlohmann::json describe_tree_file(const std::string& path, bool verify);

}  // namespace matryoshka

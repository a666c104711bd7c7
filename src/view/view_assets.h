// The viewer's page (src/view/assets/), compiled into the binary so the server needs no files and
// can serve nothing but these.
#pragma once
#include <cstddef>
#include <string_view>

namespace matryoshka {

struct ViewAsset {
  std::string_view name;          // "index.html", "viewer.js", ...
  std::string_view content_type;
  const unsigned char* data;
  size_t size;
};

// The asset with exactly this name, or nullptr.
const ViewAsset* find_view_asset(std::string_view name);

}  // namespace matryoshka

// Level file names, the manifest's JSON and the checks of formats/levels.md.
#include "lod/level_files.h"

#include <cinttypes>
#include <cstdio>
#include <filesystem>
#include <fstream>

#include "core/error.h"

namespace matryoshka {

bool parse_downsample_rule(const std::string& name, DownsampleRule& out) {
  if (name == "subsample") out = DownsampleRule::subsample;
  else if (name == "average") out = DownsampleRule::average;
  else if (name == "max") out = DownsampleRule::max;
  else return false;
  return true;
}

const char* downsample_rule_name(DownsampleRule rule) {
  switch (rule) {
    case DownsampleRule::subsample: return "subsample";
    case DownsampleRule::average: return "average";
    case DownsampleRule::max: return "max";
  }
  return "?";
}

namespace {
std::string with_extension(const std::string& volume_path, const std::string& extension) {
  std::filesystem::path p(volume_path);
  p.replace_extension(extension);
  return p.string();
}

std::string hex64(uint64_t v) {
  char text[17];
  std::snprintf(text, sizeof text, "%016" PRIx64, v);
  return text;
}

uint64_t parse_hex64(const nlohmann::json& j, const std::string& path, const std::string& field) {
  if (!j.is_string() || j.get<std::string>().size() != 16)
    fail_format(path, field, 0, "16 hexadecimal digits", j.dump());
  const std::string s = j.get<std::string>();
  uint64_t v = 0;
  for (char c : s) {
    int d = (c >= '0' && c <= '9') ? c - '0' : (c >= 'a' && c <= 'f') ? c - 'a' + 10 : -1;
    if (d < 0) fail_format(path, field, 0, "16 lowercase hexadecimal digits", s);
    v = (v << 4) | uint64_t(d);
  }
  return v;
}

const nlohmann::json& field_of(const nlohmann::json& j, const char* name, const std::string& path,
                               const std::string& where) {
  if (!j.is_object() || !j.contains(name)) fail_format(path, where + name, 0, "present", "missing");
  return j.at(name);
}

Dims parse_dims(const nlohmann::json& j, const std::string& path, const std::string& field) {
  if (!j.is_array() || j.size() != 3) fail_format(path, field, 0, "3 voxel counts", j.dump());
  Dims d;
  for (int a = 0; a < 3; ++a) {
    if (!j[a].is_number_unsigned() || j[a].get<uint64_t>() < 1 || j[a].get<uint64_t>() > kMaxAxis)
      fail_format(path, field, 0, "3 voxel counts in 1..2147483647", j.dump());
    d[a] = j[a].get<uint64_t>();
  }
  return d;
}

std::string file_name_field(const nlohmann::json& j, const std::string& path, const std::string& field) {
  if (!j.is_string() || j.get<std::string>().empty()) fail_format(path, field, 0, "a file name", j.dump());
  const std::string name = j.get<std::string>();
  // Level files sit beside the manifest: a name with a directory would point anywhere.
  if (name.find('/') != std::string::npos || name == "." || name == "..")
    fail_format(path, field, 0, "a file name without a directory", name);
  return name;
}

std::string dims_text(const Dims& d) {
  return std::to_string(d[0]) + "x" + std::to_string(d[1]) + "x" + std::to_string(d[2]);
}
}  // namespace

std::string levels_manifest_path(const std::string& volume_path) { return with_extension(volume_path, ".levels"); }
std::string level_volume_path(const std::string& volume_path, uint32_t level) {
  return with_extension(volume_path, ".L" + std::to_string(level) + ".vol");
}
std::string level_tree_path(const std::string& volume_path, uint32_t level) {
  return with_extension(volume_path, ".L" + std::to_string(level) + ".tree");
}

Dims coarser_dims(const Dims& dims) {
  Dims d;
  for (int a = 0; a < 3; ++a) {
    const uint64_t cells = dims[a] - 1;
    d[a] = cells == 0 ? 1 : (cells + 1) / 2 + 1;  // an axis of one voxel stays one voxel
  }
  return d;
}

nlohmann::json LevelsManifest::to_json() const {
  nlohmann::json list = nlohmann::json::array();
  for (const LevelEntry& e : levels)
    list.push_back({{"level", e.level}, {"scale", e.scale}, {"dims", e.dims}, {"volume", e.volume_file},
                    {"volume_fingerprint", hex64(e.volume_fingerprint)}, {"tree", e.tree_file},
                    {"tree_variant", e.tree_variant}});
  return {{"format", "matryoshka levels"},      {"version", kLevelsFormatVersion},
          {"volume", volume_file},              {"volume_fingerprint", hex64(volume_fingerprint)},
          {"volume_dims", volume_dims},         {"rule", downsample_rule_name(rule)},
          {"levels", list}};
}

LevelsManifest parse_levels_manifest(const nlohmann::json& j, const std::string& path) {
  if (!j.is_object()) fail_format(path, "(top level)", 0, "a JSON object", j.type_name());
  const auto& format = field_of(j, "format", path, "");
  if (format != "matryoshka levels") fail_format(path, "format", 0, "\"matryoshka levels\"", format.dump());
  const auto& version = field_of(j, "version", path, "");
  if (!version.is_number_unsigned() || version.get<uint64_t>() != kLevelsFormatVersion)
    fail_format(path, "version", 0, std::to_string(kLevelsFormatVersion), version.dump());
  LevelsManifest m;
  m.volume_file = file_name_field(field_of(j, "volume", path, ""), path, "volume");
  m.volume_fingerprint = parse_hex64(field_of(j, "volume_fingerprint", path, ""), path, "volume_fingerprint");
  m.volume_dims = parse_dims(field_of(j, "volume_dims", path, ""), path, "volume_dims");
  const auto& rule = field_of(j, "rule", path, "");
  if (!rule.is_string() || !parse_downsample_rule(rule.get<std::string>(), m.rule))
    fail_format(path, "rule", 0, "subsample, average or max", rule.dump());
  const auto& levels = field_of(j, "levels", path, "");
  if (!levels.is_array() || levels.empty() || levels.size() > kMaxLevels)
    fail_format(path, "levels", 0, "an array of 1.." + std::to_string(kMaxLevels) + " levels", levels.dump());
  Dims expected = m.volume_dims;
  for (size_t i = 0; i < levels.size(); ++i) {
    const std::string where = "levels[" + std::to_string(i) + "].";
    const nlohmann::json& l = levels[i];
    LevelEntry e;
    const auto& level = field_of(l, "level", path, where);
    if (!level.is_number_unsigned() || level.get<uint64_t>() != i + 1)
      fail_format(path, where + "level", 0, std::to_string(i + 1), level.dump());
    e.level = uint32_t(i + 1);
    const auto& scale = field_of(l, "scale", path, where);
    if (!scale.is_number_unsigned() || scale.get<uint64_t>() != (uint64_t(1) << e.level))
      fail_format(path, where + "scale", 0, std::to_string(uint64_t(1) << e.level), scale.dump());
    e.scale = 1u << e.level;
    e.dims = parse_dims(field_of(l, "dims", path, where), path, where + "dims");
    expected = coarser_dims(expected);
    if (e.dims != expected) fail_format(path, where + "dims", 0, dims_text(expected), dims_text(e.dims));
    e.volume_file = file_name_field(field_of(l, "volume", path, where), path, where + "volume");
    e.volume_fingerprint = parse_hex64(field_of(l, "volume_fingerprint", path, where), path, where + "volume_fingerprint");
    e.tree_file = file_name_field(field_of(l, "tree", path, where), path, where + "tree");
    const auto& variant = field_of(l, "tree_variant", path, where);
    TreeVariant v;
    if (!variant.is_string() || !parse_tree_variant(variant.get<std::string>(), v))
      fail_format(path, where + "tree_variant", 0, "normal, grouped, ordered or compact", variant.dump());
    e.tree_variant = variant.get<std::string>();
    m.levels.push_back(e);
  }
  return m;
}

LevelsManifest read_levels_manifest(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw Error(path + ": cannot open the levels file");
  nlohmann::json j = nlohmann::json::parse(in, nullptr, false);
  if (j.is_discarded()) fail_format(path, "(file)", 0, "JSON", "text that does not parse");
  return parse_levels_manifest(j, path);
}

LevelStack open_levels(const Volume& level0, bool with_trees) {
  LevelStack stack;
  stack.manifest_path = levels_manifest_path(level0.path());
  std::error_code ec;
  if (!std::filesystem::exists(stack.manifest_path, ec)) return stack;
  stack.manifest_present = true;
  const std::string rebuild = "; rebuild with 'matryoshka preprocess " + level0.path() + " -o TREE --levels N'";
  LevelsManifest m;
  try {
    m = read_levels_manifest(stack.manifest_path);
  } catch (const Error& e) {
    stack.warnings.push_back(std::string("levels: corrupt: ") + e.what() + "; using level 0 only" + rebuild);
    return stack;
  }
  if (m.volume_fingerprint != level0.fingerprint() || m.volume_dims != level0.dims()) {
    stack.warnings.push_back("levels: stale: " + stack.manifest_path + " was built from another version of " +
                             level0.path() + " (fingerprint " + hex64(m.volume_fingerprint) + ", the volume has " +
                             hex64(level0.fingerprint()) + "); using level 0 only" + rebuild);
    return stack;
  }
  const std::filesystem::path directory = std::filesystem::path(stack.manifest_path).parent_path();
  for (const LevelEntry& e : m.levels) {
    const std::string volume_path = (directory / e.volume_file).string();
    const std::string tree_path = (directory / e.tree_file).string();
    const std::string using_text = e.level == 1 ? "using level 0 only" : "using levels 0.." + std::to_string(e.level - 1);
    std::string problem;
    OpenLevel open;
    open.level = e.level;
    open.scale = e.scale;
    try {
      if (!std::filesystem::exists(volume_path, ec)) {
        problem = "missing: " + volume_path + " (level " + std::to_string(e.level) + ") does not exist";
      } else {
        open.volume = std::make_unique<Volume>(volume_path);
        if (open.volume->fingerprint() != e.volume_fingerprint || open.volume->dims() != e.dims ||
            open.volume->type() != level0.type())
          problem = "stale: " + volume_path + " is not the level-" + std::to_string(e.level) + " volume " +
                    stack.manifest_path + " lists (fingerprint " + hex64(open.volume->fingerprint()) + ", expected " +
                    hex64(e.volume_fingerprint) + ")";
        else if (with_trees && !std::filesystem::exists(tree_path, ec))
          problem = "missing: " + tree_path + " (the tree of level " + std::to_string(e.level) + ") does not exist";
        else if (with_trees) {
          open.tree = std::make_unique<IntervalTree>(tree_path);
          open.tree->check_volume(*open.volume);
        }
      }
    } catch (const Error& error) {
      // A file that breaks its format is corrupt; a good file that belongs to other data is stale.
      problem = std::string(dynamic_cast<const FormatError*>(&error) ? "corrupt: " : "stale: ") + error.what();
    }
    if (!problem.empty()) {
      stack.warnings.push_back("levels: " + problem + "; " + using_text + rebuild);
      break;
    }
    stack.levels.push_back(std::move(open));
  }
  return stack;
}

}  // namespace matryoshka

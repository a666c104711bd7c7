// info: describes a volume, a tree, a .vdb or an .h5 file, chosen by the file's first bytes.
#include <cstdio>
#include <cstring>
#include <fstream>

#include "commands.h"
#include "core/error.h"
#include "import/import.h"
#include "volume/volume.h"
#include "volume/volume_info.h"
#include "tree/interval_tree.h"
#include "tree/tree_info.h"

namespace matryoshka {

namespace {

void print_human(const nlohmann::json& j, const std::string& indent = "") {
  for (auto it = j.begin(); it != j.end(); ++it) {
    if (it->is_object()) {
      std::printf("%s%s:\n", indent.c_str(), it.key().c_str());
      print_human(*it, indent + "  ");
    } else if (it->is_array() && !it->empty() && it->front().is_object()) {
      std::printf("%s%s:\n", indent.c_str(), it.key().c_str());
      for (const auto& element : *it) {
        print_human(element, indent + "  - ");
      }
    } else {
      std::printf("%s%-22s %s\n", indent.c_str(), (it.key() + ":").c_str(),
                  it->is_string() ? it->get<std::string>().c_str() : it->dump().c_str());
    }
  }
}

}  // namespace

void register_info_command(CLI::App& app, CommandSet& commands) {
  auto* sub = app.add_subcommand("info", "Describe a volume, tree, .vdb or .h5 file");
  struct Args {
    std::string path;
    bool json = false, verify = false;
  };
  auto args = std::make_shared<Args>();
  sub->add_option("file", args->path, "The file to describe")->required();
  sub->add_flag("--json", args->json, "Print JSON");
  sub->add_flag("--verify", args->verify, "Check every brick's / chunk's checksum (reads the whole file)");
  commands.add(sub, [args] {
    std::ifstream in(args->path, std::ios::binary);
    if (!in) fail(args->path, "cannot open");
    char magic[8] = {0};
    in.read(magic, 8);
    nlohmann::json j;
    if (std::memcmp(magic, kVolumeMagic, 8) == 0) {
      Volume volume(args->path);
      if (args->verify) volume.verify_all();
      j = describe_volume(volume);
    } else if (is_tree_file(args->path)) {
      j = describe_tree_file(args->path, args->verify);
    } else {
      const ImportFormat format = detect_import_format(args->path);
      if (format == ImportFormat::vdb) j = describe_vdb(args->path);
      else if (format == ImportFormat::hdf5) j = describe_hdf5(args->path);
      else fail(args->path, "not a Matryoshka volume or tree, an OpenVDB file or an HDF5 file");
    }
    if (args->json) print_json(j);
    else print_human(j);
    return 0;
  });
}

void register_commands(CLI::App& app, CommandSet& commands) {
  register_volume_commands(app, commands);
  register_info_command(app, commands);
  register_tree_commands(app, commands);
  register_render_commands(app, commands);
  register_bench_commands(app, commands);
#ifdef MATRYOSHKA_HAVE_VIEW
  register_view_command(app, commands);
#endif
}

}  // namespace matryoshka

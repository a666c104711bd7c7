// Subcommand registration for the matryoshka CLI. Each tools/*_commands.cpp file parses the flags
// of a few subcommands and calls one library function per subcommand.
#pragma once
#include <CLI/CLI.hpp>

#include <functional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "render/render_session.h"

namespace matryoshka {

class CommandSet {
 public:
  void add(CLI::App* subcommand, std::function<int()> action) { actions_.push_back({subcommand, std::move(action)}); }
  int run() const {
    for (const auto& [subcommand, action] : actions_)
      if (subcommand->parsed()) return action();
    return 2;
  }

 private:
  std::vector<std::pair<CLI::App*, std::function<int()>>> actions_;
};

// The flags of `matryoshka render`, shared with `matryoshka-mpi render` (tools/mpi/), which takes
// every one of them: registered on a subcommand, then turned into the job they describe.
struct RenderFlags {
  std::string volume, scene, tree, output = "render.png", depth, view, direction, up, renderer, background, method;
  double march_step = 0;
  std::vector<std::string> isos;
  uint32_t size = 0, width = 0, height = 0, orbit = 0;
  double zoom = 0, lod_pixels = 0;
  int threads = 0, level = -1;
  std::string lod;
  bool json = false, no_shading = false, no_layer_culling = false;
};
void add_render_flags(CLI::App* subcommand, RenderFlags& flags);
RenderJob render_job_from_flags(const RenderFlags& flags);  // throws Error (exit code 2) on bad flags

void register_commands(CLI::App& app, CommandSet& commands);
void register_volume_commands(CLI::App& app, CommandSet& commands);
void register_tree_commands(CLI::App& app, CommandSet& commands);
void register_render_commands(CLI::App& app, CommandSet& commands);
void register_bench_commands(CLI::App& app, CommandSet& commands);
void register_info_command(CLI::App& app, CommandSet& commands);
void register_view_command(CLI::App& app, CommandSet& commands);  // when built with the viewer

// Prints JSON to stdout (pretty) — the one way commands emit --json.
void print_json(const nlohmann::json& value);
// Writes JSON to a file via temporary name and rename.
void write_json_file(const std::string& path, const nlohmann::json& value);

}  // namespace matryoshka

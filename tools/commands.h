// Subcommand registration for the matryoshka CLI. Each tools/*_commands.cpp file parses the flags
// of a few subcommands and calls one library function per subcommand.
#pragma once
#include <CLI/CLI.hpp>

#include <functional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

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

void register_commands(CLI::App& app, CommandSet& commands);
// The process's command line as main() received it (import re-runs itself in a child with it).
std::vector<std::string>& command_line();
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

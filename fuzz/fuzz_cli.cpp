// Fuzz target: the CLI argument layer (tools/*_commands.cpp) — every subcommand's flags parsed and
// converted, the commands themselves not run. Arguments are the input split at NUL bytes.
#include <CLI/CLI.hpp>

#include <string>
#include <vector>

#include "commands.h"
#include "core/error.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  std::vector<std::string> args{"matryoshka"};
  std::string current;
  for (size_t i = 0; i < size; ++i) {
    if (data[i] == 0) {
      args.push_back(current);
      current.clear();
    } else {
      current += char(data[i]);
    }
  }
  if (!current.empty()) args.push_back(current);
  if (args.size() > 64) return 0;
  std::vector<char*> argv;
  for (std::string& a : args) argv.push_back(a.data());
  CLI::App app{"matryoshka"};
  app.require_subcommand(1);
  matryoshka::CommandSet commands;
  matryoshka::register_commands(app, commands);
  try {
    app.parse(int(argv.size()), argv.data());
  } catch (const CLI::Error&) {
  } catch (const matryoshka::Error&) {
  }
  return 0;
}

// The matryoshka command: argument parsing and dispatch only. Each subcommand is a few lines over
// one library call; every piece of logic lives in src/.
#include <CLI/CLI.hpp>

#include <cstdio>
#include <iostream>

#include "commands.h"
#include "core/error.h"
#include "core/output_file.h"

int main(int argc, char** argv) {
  using namespace matryoshka;
  install_interrupt_cleanup();
  CLI::App app{"matryoshka: out-of-core isosurface raytracing of structured volumes"};
  app.require_subcommand(1);
  app.set_help_all_flag("--help-all", "Print help for every subcommand");
  CommandSet commands;
  register_commands(app, commands);
  try {
    app.parse(argc, argv);
  } catch (const CLI::CallForHelp& e) {
    return app.exit(e);
  } catch (const CLI::CallForAllHelp& e) {
    return app.exit(e);
  } catch (const CLI::ParseError& e) {
    app.exit(e);
    return 2;
  }
  try {
    return commands.run();
  } catch (const Error& e) {
    std::fprintf(stderr, "matryoshka: %s\n", e.what());
    return e.exit_code();
  } catch (const std::bad_alloc&) {
    std::fprintf(stderr, "matryoshka: out of memory\n");
    return 1;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "matryoshka: %s\n", e.what());
    return 1;
  }
}

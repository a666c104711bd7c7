// bench subcommands.
#include "commands.h"

namespace matryoshka {

void register_bench_commands(CLI::App& app, CommandSet& commands) {}

}  // namespace matryoshka

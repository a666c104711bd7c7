// tree subcommands.
#include "commands.h"

namespace matryoshka {

void register_tree_commands(CLI::App& app, CommandSet& commands) {}

}  // namespace matryoshka

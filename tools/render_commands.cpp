// render subcommands.
#include "commands.h"

namespace matryoshka {

void register_render_commands(CLI::App& app, CommandSet& commands) {}

}  // namespace matryoshka

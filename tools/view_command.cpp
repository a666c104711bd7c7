// view: the browser viewer's server.
#include <spawn.h>
#include <sys/wait.h>

#include <cstdio>

#include "commands.h"
#include "core/error.h"
#include "view/view_server.h"

extern char** environ;

namespace matryoshka {

void register_view_command(CLI::App& app, CommandSet& commands) {
  auto* sub = app.add_subcommand("view", "Serve an interactive viewer of a volume to a browser (prints its URL)");
  struct Args {
    std::string volume, tree, host = "127.0.0.1", build_tree = "ordered";
    std::vector<std::string> isos;
    int port = 8765;
    uint64_t memory = 0;
    uint32_t max_connections = 16, max_side = 4096;
    double exit_when_idle = 0;
    bool open = false;
  };
  auto args = std::make_shared<Args>();
  sub->add_option("volume", args->volume, "Volume file")->required();
  sub->add_option("--tree", args->tree, "Tree file (default: VOLUME with .tree; built in the background when missing)");
  sub->add_option("--build-tree", args->build_tree, "Variant to build when the tree is missing")->capture_default_str();
  sub->add_option("--iso", args->isos, "Initial isosurface ISOVALUE[:r,g,b,a] (repeatable)");
  sub->add_option("--port", args->port, "TCP port (0 = any free port)")->capture_default_str();
  sub->add_option("--host", args->host, "Address to bind (0.0.0.0 makes the viewer reachable from the network)")
      ->capture_default_str();
  sub->add_option("--memory", args->memory, "Bytes the sessions' layers and frame buffers may use together "
                                           "(default: a quarter of the memory available)");
  sub->add_option("--max-connections", args->max_connections, "WebSocket sessions at once")->capture_default_str();
  sub->add_option("--max-size", args->max_side, "Largest image side a client may ask for")->capture_default_str();
  sub->add_option("--exit-when-idle", args->exit_when_idle,
                  "Stop after this many seconds with no open page and no request (0 = never; for shared nodes)");
  sub->add_flag("--open", args->open, "Open the URL with xdg-open");
  commands.add(sub, [args] {
    ViewOptions o;
    o.volume_path = args->volume;
    o.tree_path = args->tree;
    if (!parse_tree_variant(args->build_tree, o.build_variant)) throw Error("--build-tree takes normal, grouped, ordered or compact", 2);
    for (const auto& iso : args->isos) o.surfaces.push_back(parse_surface(iso));
    if (args->port < 0 || args->port > 65535) throw Error("--port must be in 0..65535", 2);
    if (args->max_side < 16 || args->max_side > 16384) throw Error("--max-size must be in 16..16384", 2);
    o.port = args->port;
    o.host = args->host;
    o.memory_budget = args->memory;
    o.max_connections = args->max_connections;
    o.limits.max_side = args->max_side;
    if (!(args->exit_when_idle >= 0)) throw Error("--exit-when-idle must be >= 0 seconds", 2);
    o.idle_exit_seconds = args->exit_when_idle;
    ViewServer server(o);
    server.listen();
    std::printf("matryoshka view: %s\n", server.url().c_str());
    std::fflush(stdout);
    if (args->host == "0.0.0.0" || args->host == "::")
      std::fprintf(stderr, "matryoshka view: warning: bound to %s: anyone who can reach this machine and has the token can "
                           "see the volume; prefer the default 127.0.0.1 and ssh -L\n", args->host.c_str());
    if (args->open) {
      const std::string url = server.url();
      char* argv[] = {const_cast<char*>("xdg-open"), const_cast<char*>(url.c_str()), nullptr};
      pid_t pid;
      if (posix_spawnp(&pid, "xdg-open", nullptr, nullptr, argv, environ) != 0)
        std::fprintf(stderr, "matryoshka view: --open: xdg-open is not available; open the URL above yourself\n");
    }
    server.run();
    std::fprintf(stderr, "matryoshka view: stopped\n");
    return 0;
  });
}

}  // namespace matryoshka

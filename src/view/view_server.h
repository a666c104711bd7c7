// `matryoshka view`: an HTTP + WebSocket server (libwebsockets) that serves the viewer page and
// streams frames of one volume. Each WebSocket connection owns a render session (over the shared
// mapped volume and tree) and a worker thread; the newest state wins, JPEG while the user
// interacts, PNG once the view is still. Everything needs the access token.
#pragma once
#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "render/scene.h"
#include "tree/tree_format.h"
#include "view/view_state.h"

namespace matryoshka {

struct ViewOptions {
  std::string volume_path;
  std::string tree_path;           // empty: VOLUME with .tree; built in the background when missing
  TreeVariant build_variant = TreeVariant::ordered;
  std::vector<Surface> surfaces;   // the initial view's; empty: one surface in the middle of the range
  std::string host = "127.0.0.1";
  int port = 8765;                 // 0: any free port
  std::string token;               // empty: 128 random bits
  uint64_t memory_budget = 0;      // sessions' layers and frame buffers together; 0: default_memory_budget()
  uint32_t max_connections = 16;   // WebSocket sessions at once (each also needs memory)
  double still_seconds = 0.15;     // full-quality frame this long after the last interactive event
  double frame_target_seconds = 0.03;  // lower the resolution while interacting when frames take longer
  ViewLimits limits;
  bool handle_signals = true;      // SIGINT / SIGTERM stop the server
  double idle_exit_seconds = 0;    // > 0: stop after this long with no connection and no request
};

class ViewServer {
 public:
  explicit ViewServer(ViewOptions options);
  ~ViewServer();
  ViewServer(const ViewServer&) = delete;
  ViewServer& operator=(const ViewServer&) = delete;

  // Binds; throws Error when the address is taken or invalid. After it, url() is known.
  void listen();
  // "http://HOST:PORT/?token=TOKEN".
  std::string url() const;
  int port() const;
  // Serves until stop() or a signal; closes every connection and joins every thread before returning.
  void run();
  void stop();  // thread-safe and async-signal-safe enough: sets a flag and wakes the loop

  struct Impl;

 private:
  std::unique_ptr<Impl> impl_;
};

// Random hex token of `bytes` bytes from the kernel's generator.
std::string random_token(size_t bytes = 16);

}  // namespace matryoshka

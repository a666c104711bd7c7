// The viewer's server. Threads: one libwebsockets service loop owns every socket; each WebSocket
// connection has a worker that renders (the renderer itself runs on TBB); /frame.png renders run on
// short-lived threads; a tree build and a histogram may run in the background. Workers never touch
// a socket: they leave their output in the connection and wake the loop (lws_cancel_service).
#include "view/view_server.h"

#include <libwebsockets.h>
#include <pthread.h>
#include <signal.h>
#include <sys/random.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstdio>
#include <cstring>
#include <deque>
#include <filesystem>
#include <mutex>
#include <set>
#include <thread>

#include "core/error.h"
#include "core/progress.h"
#include "lod/level_files.h"
#include "render/render_session.h"
#include "tree/interval_tree.h"
#include "tree/tree_build.h"
#include "view/frame_encoder.h"
#include "view/view_assets.h"
#include "volume/volume.h"
#include "volume/volume_histogram.h"
#include "volume/voxel_type.h"

namespace matryoshka {

std::string random_token(size_t bytes) {
  std::vector<unsigned char> raw(bytes);
  size_t filled = 0;
  while (filled < bytes) {
    const ssize_t n = getrandom(raw.data() + filled, bytes - filled, 0);
    if (n < 0) {
      if (errno == EINTR) continue;
      throw Error("cannot read random bytes for the access token");
    }
    filled += size_t(n);
  }
  static const char hex[] = "0123456789abcdef";
  std::string token;
  for (unsigned char c : raw) {
    token += hex[c >> 4];
    token += hex[c & 15];
  }
  return token;
}

namespace {

using Clock = std::chrono::steady_clock;
constexpr const char* kProtocolName = "matryoshka-view";
// What a connection needs before its first frame: a 512^2 frame's float, depth and byte buffers and
// the renderer's chunk buffers. A new connection is refused ("busy") when this does not fit.
constexpr uint64_t kConnectionFloorBytes = 10ull << 20;
constexpr int kMaxConcurrentStills = 2;  // /frame.png renders at once

double seconds_since(Clock::time_point t) { return std::chrono::duration<double>(Clock::now() - t).count(); }

bool constant_time_equal(const std::string& a, const std::string& b) {
  if (a.size() != b.size()) return false;
  unsigned char diff = 0;
  for (size_t i = 0; i < a.size(); ++i) diff |= (unsigned char)(a[i] ^ b[i]);
  return diff == 0;
}

std::vector<uint8_t> with_headroom(const void* data, size_t size) {
  std::vector<uint8_t> out(LWS_PRE + size);
  std::memcpy(out.data() + LWS_PRE, data, size);
  return out;
}

std::string json_text(const nlohmann::json& j) { return j.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace); }

struct HttpResponse {
  unsigned status = 200;
  std::string content_type = "text/plain; charset=utf-8";
  std::vector<uint8_t> body;
  std::vector<std::pair<std::string, std::string>> headers;  // name with the colon, value
  std::atomic<bool> ready{false};
  void set_text(unsigned code, const std::string& text) {
    status = code;
    content_type = "text/plain; charset=utf-8";
    body.assign(text.begin(), text.end());
    body.push_back('\n');
  }
};

struct HttpState {
  std::shared_ptr<HttpResponse> response;
  size_t sent = 0;
  bool headers_sent = false;
};

struct Connection;

// lws hands every callback this plain, zeroed memory; it only points at C++ objects.
struct SessionData {
  HttpState* http;
  Connection* connection;
};

}  // namespace

struct ViewServer::Impl {
  ViewOptions options;
  std::shared_ptr<const Volume> volume;
  std::shared_ptr<const LevelStack> levels;
  Scene base_scene;
  ViewState initial;
  std::string token, cookie_name;
  lws_protocols protocols[3] = {};
  lws_context* context = nullptr;
  int bound_port = 0;
  std::atomic<bool> stopping{false};
  uint64_t memory_budget = 0;
  std::atomic<uint64_t> memory_used{0};

  // Shared state written by background threads, read by the loop and the workers.
  std::mutex state_mutex;
  std::shared_ptr<const IntervalTree> tree;
  nlohmann::json tree_status;  // {state: building|ready|failed, fraction, label, message}
  nlohmann::json histogram;    // null until computed
  bool status_changed = false;
  bool tree_became_ready = false;

  std::thread builder, histogram_thread, signal_thread;
  struct Job {
    std::thread thread;
    std::shared_ptr<std::atomic<bool>> done;
  };
  std::mutex jobs_mutex;
  std::vector<Job> jobs;
  std::atomic<int> stills_running{0};
  std::atomic<int> live_connections{0};        // WebSocket connections open
  std::atomic<int64_t> last_activity_ns{0};    // steady clock of the last request or message

  // Service-thread only.
  std::set<Connection*> connections;
  std::vector<std::pair<lws*, std::shared_ptr<HttpResponse>>> waiting_http;

  explicit Impl(ViewOptions o) : options(std::move(o)) {}

  std::shared_ptr<const IntervalTree> current_tree() {
    std::lock_guard<std::mutex> lock(state_mutex);
    return tree;
  }
  void wake() {
    if (context) lws_cancel_service(context);
  }
  nlohmann::json hello() {
    const VolumeHeader& h = volume->header();
    nlohmann::json j = {
        {"type", "hello"},
        {"volume",
         {{"name", std::filesystem::path(volume->path()).filename().string()},
          {"dims", {h.dims[0], h.dims[1], h.dims[2]}},
          {"type", voxel_type_name(h.type)},
          {"spacing", {h.spacing[0], h.spacing[1], h.spacing[2]}},
          {"min", h.value_min},
          {"max", h.value_max},
          {"integer", !is_float_type(h.type)},
          {"bytes", volume->file_size()}}},
        {"state", view_state_to_json(initial)},
        {"limits",
         {{"max_side", options.limits.max_side},
          {"max_surfaces", options.limits.max_surfaces},
          {"max_message_bytes", options.limits.max_message_bytes}}},
        {"still_seconds", options.still_seconds}};
    std::lock_guard<std::mutex> lock(state_mutex);
    j["tree"] = tree_status;
    j["histogram"] = histogram;
    return j;
  }

  bool authorised(lws* wsi);
  int handle_http(lws* wsi, SessionData* pss, const std::string& path);
  int write_http(lws* wsi, SessionData* pss);
  void start_still(lws* wsi, const std::shared_ptr<HttpResponse>& response);
  void on_wake();
  void build_tree_in_background(const std::string& tree_path);
  void join_finished_jobs(bool all);
};

namespace {

// One WebSocket client: the newest requested state, a worker that renders it, and what is waiting
// to be sent (text messages in order, and at most one frame: a newer frame replaces an unsent one).
struct Connection {
  ViewServer::Impl* server;
  lws* wsi;
  std::string rx;  // message being assembled (service thread)
  bool rx_overflow = false;
  ViewState requested;  // the client's state so far (service thread); partial updates apply to it

  std::mutex mutex;
  std::condition_variable wakeup;
  bool stop = false, has_pending = false, pending_interactive = false, poke = false;
  ViewState pending;
  uint64_t pending_seq = 0;
  std::deque<std::vector<uint8_t>> texts;
  std::vector<uint8_t> frame;  // with LWS_PRE headroom; empty: none
  bool close_after_send = false;
  uint64_t bytes_accounted = 0;  // worker only
  std::thread worker;

  Connection(ViewServer::Impl* s, lws* w) : server(s), wsi(w), requested(s->initial) {}

  void push_text(const nlohmann::json& j, bool wake_loop) {
    const std::string text = json_text(j);
    {
      std::lock_guard<std::mutex> lock(mutex);
      texts.push_back(with_headroom(text.data(), text.size()));
    }
    if (wake_loop) server->wake();
  }
  void push_error(const std::string& message, uint64_t seq, bool wake_loop) {
    push_text({{"type", "error"}, {"message", message}, {"seq", seq}}, wake_loop);
  }
  bool has_output() {
    std::lock_guard<std::mutex> lock(mutex);
    return !texts.empty() || !frame.empty() || close_after_send;
  }
  void shutdown() {
    {
      std::lock_guard<std::mutex> lock(mutex);
      stop = true;
    }
    wakeup.notify_all();
    if (worker.joinable()) worker.join();
    server->memory_used -= bytes_accounted;
    bytes_accounted = 0;
  }
  void account(uint64_t bytes) {
    server->memory_used += bytes;
    server->memory_used -= bytes_accounted;
    bytes_accounted = bytes;
  }
  void work();
};

uint64_t session_bytes(const RenderSession& session, const FrameResult& frame, uint32_t width, uint32_t height) {
  const uint64_t pixels = uint64_t(width) * height;
  // Float RGBA + double depth kept in the frame (at the size of the storage it holds, which a
  // smaller drag frame reuses), 8-bit RGBA and the encoded copy while encoding.
  const uint64_t image = std::max<uint64_t>(pixels, frame.image.depth.capacity()) * (16 + 8 + 4 + 4);
  return session.layer_bytes() + image + (4ull << 20);
}

void Connection::work() {
  ViewState state = server->initial;
  uint64_t seq = 0;
  bool have_state = false, need_still = false;
  int divisor = 1;  // resolution divisor while interacting: 1, 2 or 4
  Clock::time_point last_event = Clock::now();
  const auto still_delay = std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(server->options.still_seconds));
  std::unique_ptr<RenderSession> session;
  FrameResult result;
  for (;;) {
    bool fresh = false, interactive = false, poked = false;
    {
      std::unique_lock<std::mutex> lock(mutex);
      auto ready = [&] { return stop || has_pending || poke; };
      if (need_still) wakeup.wait_until(lock, last_event + still_delay, ready);
      else wakeup.wait(lock, ready);
      if (stop) return;
      if (has_pending) {
        state = pending;
        seq = pending_seq;
        interactive = pending_interactive;
        has_pending = false;
        fresh = have_state = true;
        last_event = Clock::now();
      }
      poked = poke;
      poke = false;
    }
    if (!have_state) continue;
    const bool still_due = need_still && Clock::now() >= last_event + still_delay;
    if (!fresh && !still_due && !poked) continue;
    const bool still = !(fresh && interactive);  // a still frame: full resolution, lossless
    auto tree = server->current_tree();
    if (!tree) continue;  // the loop pokes every worker once the tree is built
    try {
      const Scene scene = scene_for_view(server->base_scene, state);
      const Clock::time_point start = Clock::now();
      if (!session) session = std::make_unique<RenderSession>(scene, server->volume, tree, server->levels);
      else session->set_scene(scene);  // re-queries only when the isovalues changed
      const bool queried = !session->prepared();
      session->prepare();
      const uint64_t needed = session_bytes(*session, result, state.width, state.height);
      if (server->memory_used.load() - bytes_accounted + needed > server->memory_budget) {
        const uint64_t layers = session->layer_bytes();
        session.reset();
        account(0);
        char text[256];
        std::snprintf(text, sizeof text,
                      "busy: this view needs %.1f MB (layers %.1f MB) and the viewer's memory budget of %.1f MB is "
                      "in use; close other tabs or restart with a larger --memory",
                      needed / 1e6, layers / 1e6, server->memory_budget / 1e6);
        push_error(text, seq, true);
        need_still = false;
        continue;
      }
      account(needed);
      CameraSpec camera = scene.camera;
      if (!still) {
        camera.width = std::max<uint32_t>(1, state.width / divisor);
        camera.height = std::max<uint32_t>(1, state.height / divisor);
      }
      session->render(camera, result);
      const double render_seconds = seconds_since(start);
      const Clock::time_point encode_start = Clock::now();
      const FrameFormat format = still ? FrameFormat::png : FrameFormat::jpeg;
      const std::vector<uint8_t> image = encode_frame(format, result.image, scene.background.data());
      const double encode_seconds = seconds_since(encode_start);
      const double seconds = render_seconds + encode_seconds;
      if (!still) {
        // Hold the frame rate while the user drags: halve the resolution when a frame is slow,
        // double it back when the full-size frame would fit the target again.
        if (seconds > server->options.frame_target_seconds && divisor < 4) divisor *= 2;
        else if (divisor > 1 && seconds * 4 < server->options.frame_target_seconds) divisor /= 2;
      }
      uint64_t active = 0;
      for (uint64_t a : session->active_cells()) active += a;
      const nlohmann::json header = {{"type", "frame"},
                                     {"seq", seq},
                                     {"format", still ? "png" : "jpeg"},
                                     {"final", still},
                                     {"width", result.image.width},
                                     {"height", result.image.height},
                                     {"view_width", state.width},
                                     {"view_height", state.height},
                                     {"seconds", seconds},
                                     {"render_seconds", render_seconds},
                                     {"frame_seconds", result.seconds},
                                     {"encode_seconds", encode_seconds},
                                     {"queried", queried},
                                     {"query_seconds", queried ? session->query_seconds() : 0.0},
                                     {"active_cells", active},
                                     {"active_cells_per_surface", session->active_cells()},
                                     {"bytes_touched", server->volume->bytes_touched()},
                                     {"level", result.level},
                                     {"state", view_state_to_json(state)}};
      const std::string head = json_text(header);
      std::vector<uint8_t> message(LWS_PRE + 4 + head.size() + image.size());
      const uint32_t head_size = uint32_t(head.size());
      uint8_t* p = message.data() + LWS_PRE;
      for (int k = 0; k < 4; ++k) p[k] = uint8_t(head_size >> (8 * k));  // little-endian
      std::memcpy(p + 4, head.data(), head.size());
      std::memcpy(p + 4 + head.size(), image.data(), image.size());
      {
        std::lock_guard<std::mutex> lock(mutex);
        frame = std::move(message);  // latest wins: an unsent older frame is dropped
      }
      server->wake();
      need_still = !still;
    } catch (const std::exception& e) {
      push_error(e.what(), seq, true);
      need_still = false;
    }
  }
}

int send_status(lws* wsi, SessionData* pss, unsigned code, const std::string& text) {
  auto response = std::make_shared<HttpResponse>();
  response->set_text(code, text);
  response->ready = true;
  delete pss->http;
  pss->http = new HttpState{response};
  lws_callback_on_writable(wsi);
  return 0;
}

std::string header_value(lws* wsi, lws_token_indexes token) {
  const int length = lws_hdr_total_length(wsi, token);
  if (length <= 0 || length > 16384) return "";
  std::string value(size_t(length) + 1, '\0');
  if (lws_hdr_copy(wsi, value.data(), length + 1, token) < 0) return "";
  value.resize(size_t(length));
  return value;
}

std::string url_argument(lws* wsi, const char* name_with_equals, size_t limit) {
  std::vector<char> buffer(limit + 64);
  const char* value = lws_get_urlarg_by_name(wsi, name_with_equals, buffer.data(), int(buffer.size()));
  return value ? std::string(value) : std::string();
}

// Host header characters a browser sends for host:port, an IPv4 or an [IPv6] address.
bool plain_host(const std::string& host) {
  if (host.empty() || host.size() > 255) return false;
  for (char c : host)
    if (!(std::isalnum((unsigned char)c) || c == '.' || c == ':' || c == '-' || c == '[' || c == ']')) return false;
  return true;
}

int callback(lws* wsi, lws_callback_reasons reason, void* user, void* in, size_t len) {
  lws_context* context = lws_get_context(wsi);
  auto* server = context ? static_cast<ViewServer::Impl*>(lws_context_user(context)) : nullptr;
  auto* pss = static_cast<SessionData*>(user);
  if (!server) return lws_callback_http_dummy(wsi, reason, user, in, len);
  switch (reason) {
    case LWS_CALLBACK_EVENT_WAIT_CANCELLED:
      server->on_wake();
      return 0;

    case LWS_CALLBACK_HTTP: {
      server->last_activity_ns = Clock::now().time_since_epoch().count();
      const std::string path(static_cast<const char*>(in), strnlen(static_cast<const char*>(in), len ? len : 4096));
      return server->handle_http(wsi, pss, path);
    }
    case LWS_CALLBACK_HTTP_WRITEABLE:
      return server->write_http(wsi, pss);
    case LWS_CALLBACK_HTTP_DROP_PROTOCOL:
    case LWS_CALLBACK_CLOSED_HTTP:
      if (pss) {
        delete pss->http;
        pss->http = nullptr;
      }
      std::erase_if(server->waiting_http, [&](const auto& w) { return w.first == wsi; });
      return 0;

    case LWS_CALLBACK_HTTP_CONFIRM_UPGRADE: {
      // The WebSocket upgrade needs the token too (cookie or ?token=), and a page of our own origin.
      const std::string origin = header_value(wsi, WSI_TOKEN_ORIGIN);
      const std::string host = header_value(wsi, WSI_TOKEN_HOST);
      const bool same_origin = origin.empty() || origin == "http://" + host || origin == "https://" + host;
      if (!server->authorised(wsi) || !same_origin) {
        lws_return_http_status(wsi, HTTP_STATUS_FORBIDDEN, "forbidden: the viewer needs its access token");
        return 1;
      }
      return 0;
    }
    case LWS_CALLBACK_FILTER_PROTOCOL_CONNECTION:
      return server->authorised(wsi) ? 0 : 1;

    case LWS_CALLBACK_ESTABLISHED: {
      ++server->live_connections;
      auto* c = new Connection(server, wsi);
      pss->connection = c;
      server->connections.insert(c);
      if (server->connections.size() > server->options.max_connections ||
          server->memory_used.load() + kConnectionFloorBytes > server->memory_budget) {
        char text[256];
        std::snprintf(text, sizeof text,
                      "busy: the viewer serves %zu connections and %.1f of its %.1f MB memory budget is in use; "
                      "close another tab or restart with a larger --memory",
                      server->connections.size() - 1, server->memory_used.load() / 1e6, server->memory_budget / 1e6);
        c->push_text({{"type", "busy"}, {"message", text}}, false);
        c->close_after_send = true;
      } else {
        c->push_text(server->hello(), false);
        c->worker = std::thread([c] { c->work(); });
      }
      lws_callback_on_writable(wsi);
      return 0;
    }
    case LWS_CALLBACK_RECEIVE: {
      Connection* c = pss ? pss->connection : nullptr;
      if (!c || c->close_after_send) return 0;
      if (lws_frame_is_binary(wsi)) {
        c->rx_overflow = true;  // dropped whole; answered once complete
      } else if (!c->rx_overflow) {
        if (c->rx.size() + len > server->options.limits.max_message_bytes) {
          c->rx_overflow = true;
          c->rx.clear();
          c->rx.shrink_to_fit();
        } else {
          c->rx.append(static_cast<const char*>(in), len);
        }
      }
      if (!lws_is_final_fragment(wsi) || lws_remaining_packet_payload(wsi)) return 0;
      if (c->rx_overflow) {
        c->push_error("message refused: text JSON of at most " + std::to_string(server->options.limits.max_message_bytes) +
                          " bytes expected",
                      0, false);
      } else {
        uint64_t seq = 0;
        try {
          ViewMessage m = parse_view_message(c->rx, c->requested, server->options.limits, seq);
          c->requested = m.state;
          {
            std::lock_guard<std::mutex> lock(c->mutex);
            c->pending = std::move(m.state);
            c->pending_seq = m.seq;
            c->pending_interactive = m.interactive;
            c->has_pending = true;  // replaces any state the worker has not picked up: latest wins
          }
          c->wakeup.notify_one();
        } catch (const std::exception& e) {
          c->push_error(e.what(), seq, false);
        }
      }
      c->rx.clear();
      c->rx_overflow = false;
      if (c->has_output()) lws_callback_on_writable(wsi);
      return 0;
    }
    case LWS_CALLBACK_SERVER_WRITEABLE: {
      Connection* c = pss ? pss->connection : nullptr;
      if (!c) return 0;
      std::vector<uint8_t> message;
      bool binary = false, more = false, close = false;
      {
        std::lock_guard<std::mutex> lock(c->mutex);
        if (!c->texts.empty()) {
          message = std::move(c->texts.front());
          c->texts.pop_front();
        } else if (!c->frame.empty()) {
          message = std::move(c->frame);
          c->frame.clear();
          binary = true;
        }
        more = !c->texts.empty() || !c->frame.empty();
        close = c->close_after_send && !more;
      }
      if (!message.empty()) {
        const int n = lws_write(wsi, message.data() + LWS_PRE, message.size() - LWS_PRE,
                                binary ? LWS_WRITE_BINARY : LWS_WRITE_TEXT);
        if (n < 0) return -1;
      }
      if (close) {
        static const char reason_text[] = "busy";
        lws_close_reason(wsi, LWS_CLOSE_STATUS_POLICY_VIOLATION, (unsigned char*)reason_text, sizeof reason_text - 1);
        return -1;
      }
      if (more) lws_callback_on_writable(wsi);
      return 0;
    }
    case LWS_CALLBACK_CLOSED: {
      Connection* c = pss ? pss->connection : nullptr;
      if (c) {
        --server->live_connections;
        server->last_activity_ns = Clock::now().time_since_epoch().count();
        server->connections.erase(c);
        c->shutdown();
        delete c;
        pss->connection = nullptr;
      }
      return 0;
    }
    default:
      return lws_callback_http_dummy(wsi, reason, user, in, len);
  }
}

}  // namespace

bool ViewServer::Impl::authorised(lws* wsi) {
  const std::string from_url = url_argument(wsi, "token=", 256);
  if (!from_url.empty() && constant_time_equal(from_url, token)) return true;
  const std::string cookies = header_value(wsi, WSI_TOKEN_HTTP_COOKIE);
  size_t pos = 0;
  while (pos < cookies.size()) {
    size_t end = cookies.find(';', pos);
    if (end == std::string::npos) end = cookies.size();
    std::string part = cookies.substr(pos, end - pos);
    part.erase(0, part.find_first_not_of(' '));
    const std::string prefix = cookie_name + "=";
    if (part.compare(0, prefix.size(), prefix) == 0 && constant_time_equal(part.substr(prefix.size()), token)) return true;
    pos = end + 1;
  }
  return false;
}

int ViewServer::Impl::handle_http(lws* wsi, SessionData* pss, const std::string& path) {
  if (!pss) return 1;
  if (!authorised(wsi)) return send_status(wsi, pss, 403, "403 forbidden: the viewer needs its access token (open the URL it printed)");
  auto response = std::make_shared<HttpResponse>();
  response->headers.push_back({"cache-control:", "no-store"});
  response->headers.push_back({"x-content-type-options:", "nosniff"});
  response->headers.push_back({"referrer-policy:", "no-referrer"});
  std::string name = path;
  if (name == "/" || name.empty()) name = "/index.html";
  if (name == "/frame.png") {
    start_still(wsi, response);
    delete pss->http;
    pss->http = new HttpState{response};
    lws_set_timeout(wsi, PENDING_TIMEOUT_HTTP_CONTENT, 300);
    return 0;
  }
  if (name == "/info.json") {
    const std::string text = json_text(hello());
    response->content_type = "application/json";
    response->body.assign(text.begin(), text.end());
  } else if (const ViewAsset* asset = name.size() > 1 ? find_view_asset(std::string_view(name).substr(1)) : nullptr) {
    response->content_type = std::string(asset->content_type);
    response->body.assign(asset->data, asset->data + asset->size);
    if (name == "/index.html") {
      // The cookie lets the page's own requests (scripts, the WebSocket) carry the token; it is
      // named for the port so two viewers on one host do not overwrite each other's.
      response->headers.push_back({"set-cookie:", cookie_name + "=" + token + "; Path=/; HttpOnly; SameSite=Strict"});
      std::string host = header_value(wsi, WSI_TOKEN_HOST);
      std::string connect = "'self'";
      if (plain_host(host)) connect += " ws://" + host + " wss://" + host;
      response->headers.push_back(
          {"content-security-policy:", "default-src 'none'; script-src 'self'; style-src 'self'; img-src 'self' blob: data:; "
                                       "connect-src " + connect + "; frame-ancestors 'none'; base-uri 'none'; form-action 'none'"});
    }
  } else {
    return send_status(wsi, pss, 404, "404 not found");
  }
  response->ready = true;
  delete pss->http;
  pss->http = new HttpState{response};
  lws_callback_on_writable(wsi);
  return 0;
}

int ViewServer::Impl::write_http(lws* wsi, SessionData* pss) {
  if (!pss || !pss->http) return 0;
  HttpState& h = *pss->http;
  if (!h.response->ready.load()) return 0;
  const HttpResponse& r = *h.response;
  if (!h.headers_sent) {
    std::vector<unsigned char> buffer(LWS_PRE + 8192);
    unsigned char *start = buffer.data() + LWS_PRE, *p = start, *end = buffer.data() + buffer.size() - 1;
    if (lws_add_http_common_headers(wsi, r.status, r.content_type.c_str(), r.body.size(), &p, end)) return 1;
    for (const auto& [name, value] : r.headers)
      if (lws_add_http_header_by_name(wsi, (const unsigned char*)name.c_str(), (const unsigned char*)value.data(),
                                      int(value.size()), &p, end))
        return 1;
    if (lws_finalize_write_http_header(wsi, start, &p, end)) return 1;
    h.headers_sent = true;
    lws_callback_on_writable(wsi);
    return 0;
  }
  const size_t chunk = std::min<size_t>(r.body.size() - h.sent, 64 << 10);
  const bool last = h.sent + chunk == r.body.size();
  std::vector<unsigned char> buffer(LWS_PRE + chunk);
  if (chunk) std::memcpy(buffer.data() + LWS_PRE, r.body.data() + h.sent, chunk);
  if (lws_write(wsi, buffer.data() + LWS_PRE, chunk, last ? LWS_WRITE_HTTP_FINAL : LWS_WRITE_HTTP) != int(chunk)) return 1;
  h.sent += chunk;
  if (!last) {
    lws_callback_on_writable(wsi);
    return 0;
  }
  delete pss->http;
  pss->http = nullptr;
  return lws_http_transaction_completed(wsi) ? -1 : 0;
}

void ViewServer::Impl::start_still(lws* wsi, const std::shared_ptr<HttpResponse>& response) {
  ViewState state = initial;
  try {
    const std::string text = url_argument(wsi, "state=", options.limits.max_message_bytes);
    if (!text.empty()) apply_view_state_text(text, state, options.limits);
  } catch (const std::exception& e) {
    response->set_text(400, std::string("400 ") + e.what());
    response->ready = true;
    lws_callback_on_writable(wsi);
    return;
  }
  auto tree_now = current_tree();
  if (!tree_now) {
    response->set_text(503, "503 the tree is still being built; try again when the page shows it is ready");
  } else if (stills_running.fetch_add(1) >= kMaxConcurrentStills) {
    --stills_running;
    response->set_text(503, "503 busy: other full-resolution frames are being rendered; try again");
  } else if (memory_used.load() + kConnectionFloorBytes > memory_budget) {
    --stills_running;
    response->set_text(503, "503 busy: the viewer's memory budget is in use");
  } else {
    auto done = std::make_shared<std::atomic<bool>>(false);
    std::thread t([this, response, state, tree_now, done] {
      uint64_t accounted = 0;
      try {
        RenderSession session(scene_for_view(base_scene, state), volume, tree_now, levels);
        session.prepare();
        FrameResult frame;
        accounted = session_bytes(session, frame, state.width, state.height);
        memory_used += accounted;
        if (memory_used.load() > memory_budget) throw Error("busy: the viewer's memory budget is in use");
        session.render(session.scene().camera, frame);
        response->body = encode_png(frame.image, base_scene.background.data());
        response->content_type = "image/png";
        response->headers.push_back({"content-disposition:", "inline; filename=\"matryoshka.png\""});
      } catch (const std::exception& e) {
        response->headers.clear();
        response->set_text(std::string(e.what()).rfind("busy", 0) == 0 ? 503 : 400, e.what());
      }
      memory_used -= accounted;
      --stills_running;
      response->ready = true;
      done->store(true);
      wake();
    });
    std::lock_guard<std::mutex> lock(jobs_mutex);
    jobs.push_back({std::move(t), done});
    waiting_http.push_back({wsi, response});
    return;
  }
  response->ready = true;
  lws_callback_on_writable(wsi);
}

void ViewServer::Impl::join_finished_jobs(bool all) {
  std::vector<Job> finished;
  {
    std::lock_guard<std::mutex> lock(jobs_mutex);
    for (auto it = jobs.begin(); it != jobs.end();) {
      if (all || it->done->load()) {
        finished.push_back(std::move(*it));
        it = jobs.erase(it);
      } else {
        ++it;
      }
    }
  }
  for (Job& j : finished) j.thread.join();
}

void ViewServer::Impl::on_wake() {
  if (stopping.load()) return;
  nlohmann::json status;
  bool poke = false;
  {
    std::lock_guard<std::mutex> lock(state_mutex);
    if (status_changed) {
      status = {{"type", "status"}, {"tree", tree_status}, {"histogram", histogram}};
      status_changed = false;
    }
    poke = tree_became_ready;
    tree_became_ready = false;
  }
  for (Connection* c : connections) {
    if (c->close_after_send) {
      lws_callback_on_writable(c->wsi);
      continue;
    }
    if (!status.is_null()) c->push_text(status, false);
    if (poke) {
      {
        std::lock_guard<std::mutex> lock(c->mutex);
        c->poke = true;
      }
      c->wakeup.notify_one();
    }
    if (c->has_output()) lws_callback_on_writable(c->wsi);
  }
  for (auto it = waiting_http.begin(); it != waiting_http.end();) {
    if (it->second->ready.load()) {
      lws_callback_on_writable(it->first);
      it = waiting_http.erase(it);
    } else {
      ++it;
    }
  }
  join_finished_jobs(false);
}

void ViewServer::Impl::build_tree_in_background(const std::string& tree_path) {
  {
    std::lock_guard<std::mutex> lock(state_mutex);
    tree_status = {{"state", "building"}, {"fraction", 0.0}, {"label", "preprocess"}, {"path", tree_path}};
  }
  builder = std::thread([this, tree_path] {
    // Meters made on this thread (the build's) report here; throwing Cancelled on shutdown unwinds
    // the build, which removes its unfinished file.
    Progress::ObserverScope scope([this](const std::string& label, uint64_t done, uint64_t total) {
      {
        std::lock_guard<std::mutex> lock(state_mutex);
        tree_status["fraction"] = total ? double(done) / double(total) : 0.0;
        tree_status["label"] = label;
        status_changed = true;
      }
      wake();
      if (stopping.load()) throw Cancelled(label);
    });
    try {
      TreeBuildOptions o;
      o.variant = options.build_variant;
      // The build's budget is preprocess's default, not --memory (which bounds the sessions).
      o.show_progress = false;
      const TreeBuildReport report = build_tree(*volume, tree_path, o);
      auto opened = std::make_shared<const IntervalTree>(tree_path);
      opened->check_volume(*volume);
      std::lock_guard<std::mutex> lock(state_mutex);
      tree = std::move(opened);
      tree_status = {{"state", "ready"}, {"path", tree_path}, {"built_seconds", report.seconds},
                     {"variant", tree_variant_name(report.variant)}};
      status_changed = tree_became_ready = true;
      std::fprintf(stderr, "matryoshka view: built %s (%s, %.1f s)\n", tree_path.c_str(), tree_variant_name(report.variant),
                   report.seconds);
    } catch (const std::exception& e) {
      std::lock_guard<std::mutex> lock(state_mutex);
      tree_status = {{"state", "failed"}, {"path", tree_path}, {"message", e.what()}};
      status_changed = true;
      if (!stopping.load()) std::fprintf(stderr, "matryoshka view: tree build failed: %s\n", e.what());
    }
    wake();
  });
}

ViewServer::ViewServer(ViewOptions options) : impl_(std::make_unique<Impl>(std::move(options))) {
  Impl& s = *impl_;
  if (s.options.handle_signals) {
    // Before any thread exists, so every thread inherits the mask and only sigwait sees the signals.
    sigset_t set;
    sigemptyset(&set);
    sigaddset(&set, SIGINT);
    sigaddset(&set, SIGTERM);
    pthread_sigmask(SIG_BLOCK, &set, nullptr);
  }
  s.volume = std::make_shared<const Volume>(s.options.volume_path);
  // Levels of detail, opened once like the volume and tree and shared by every connection.
  s.levels = std::make_shared<const LevelStack>(open_levels(*s.volume, true));
  for (const std::string& w : s.levels->warnings) std::fprintf(stderr, "matryoshka view: warning: %s\n", w.c_str());
  s.token = s.options.token.empty() ? random_token() : s.options.token;
  s.memory_budget = s.options.memory_budget ? s.options.memory_budget : default_memory_budget();
  s.base_scene.volume_path = s.options.volume_path;
  s.base_scene.tree_path = s.options.tree_path.empty() ? default_tree_for_volume(s.options.volume_path) : s.options.tree_path;
  s.initial.surfaces = s.options.surfaces;
  if (s.initial.surfaces.empty()) {
    Surface mid;
    const VolumeHeader& h = s.volume->header();
    mid.isovalue = is_float_type(h.type) ? 0.5 * (h.value_min + h.value_max) : std::floor(0.5 * (h.value_min + h.value_max));
    s.initial.surfaces.push_back(mid);
  }
  if (s.initial.surfaces.size() > s.options.limits.max_surfaces) throw Error("view: too many --iso surfaces", 2);
  s.base_scene.surfaces = s.initial.surfaces;
}

ViewServer::~ViewServer() {
  stop();
  Impl& s = *impl_;
  if (s.builder.joinable()) s.builder.join();
  if (s.histogram_thread.joinable()) s.histogram_thread.join();
  if (s.signal_thread.joinable()) s.signal_thread.join();
  s.join_finished_jobs(true);
  if (s.context) lws_context_destroy(s.context);
}

void ViewServer::listen() {
  Impl& s = *impl_;
  lws_set_log_level(LLL_ERR, [](int, const char* line) { std::fprintf(stderr, "matryoshka view: lws: %s", line); });
  s.protocols[0] = {"http", callback, sizeof(SessionData), 0, 0, nullptr, 0};
  s.protocols[1] = {kProtocolName, callback, sizeof(SessionData), 4096, 0, nullptr, 0};
  s.protocols[2] = {nullptr, nullptr, 0, 0, 0, nullptr, 0};
  lws_context_creation_info info;
  std::memset(&info, 0, sizeof info);
  info.port = s.options.port;
  std::string host = s.options.host == "localhost" ? "127.0.0.1" : s.options.host;
  const bool any = host == "0.0.0.0" || host == "::" || host.empty();
  info.iface = any ? nullptr : host.c_str();
  if (host.find(':') == std::string::npos) info.options |= LWS_SERVER_OPTION_DISABLE_IPV6;
  info.options |= LWS_SERVER_OPTION_VALIDATE_UTF8;
  info.protocols = s.protocols;
  info.user = &s;
  info.max_http_header_data = 16384;
  info.max_http_header_pool = 32;
  info.fd_limit_per_thread = 64 + 4 * s.options.max_connections;
  info.timeout_secs = 20;
  info.keepalive_timeout = 5;
  s.context = lws_create_context(&info);
  if (!s.context) throw Error("view: cannot listen on " + s.options.host + ":" + std::to_string(s.options.port) +
                              " (address in use or not on this machine; --port 0 picks a free port)");
  lws_vhost* vhost = lws_get_vhost_by_name(s.context, "default");
  s.bound_port = vhost ? lws_get_vhost_listen_port(vhost) : s.options.port;
  s.cookie_name = "matryoshka_token_" + std::to_string(s.bound_port);

  // Background work starts once the loop can be woken.
  s.histogram_thread = std::thread([&s] {
    try {
      const VolumeHistogram h = compute_histogram(*s.volume, 128);
      std::lock_guard<std::mutex> lock(s.state_mutex);
      s.histogram = h.to_json();
      s.status_changed = true;
    } catch (const std::exception& e) {
      std::fprintf(stderr, "matryoshka view: histogram: %s\n", e.what());
    }
    s.wake();
  });
  const std::string tree_path = s.base_scene.tree_path;
  if (std::filesystem::exists(tree_path)) {
    auto tree = std::make_shared<const IntervalTree>(tree_path);
    tree->check_volume(*s.volume);
    std::lock_guard<std::mutex> lock(s.state_mutex);
    s.tree = std::move(tree);
    s.tree_status = {{"state", "ready"}, {"path", tree_path}, {"variant", tree_variant_name(s.tree->variant())}};
  } else {
    std::fprintf(stderr, "matryoshka view: no tree at %s; building it (the page shows the progress)\n", tree_path.c_str());
    s.build_tree_in_background(tree_path);
  }
  // The watcher: signals (when handled here) and the idle limit, checked every 200 ms.
  s.last_activity_ns = Clock::now().time_since_epoch().count();
  s.signal_thread = std::thread([&s] {
    sigset_t set;
    sigemptyset(&set);
    sigaddset(&set, SIGINT);
    sigaddset(&set, SIGTERM);
    const timespec tick{0, 200'000'000};
    while (!s.stopping.load()) {
      const int sig = s.options.handle_signals ? sigtimedwait(&set, nullptr, &tick) : (nanosleep(&tick, nullptr), 0);
      if (sig == SIGINT || sig == SIGTERM) {
        std::fprintf(stderr, "matryoshka view: %s, stopping\n", sig == SIGINT ? "interrupted" : "terminated");
        s.stopping = true;
        s.wake();
      }
      const double idle = std::chrono::duration<double>(Clock::now().time_since_epoch() -
                                                        Clock::duration(s.last_activity_ns.load())).count();
      if (s.options.idle_exit_seconds > 0 && s.live_connections.load() == 0 && idle > s.options.idle_exit_seconds) {
        std::fprintf(stderr, "matryoshka view: idle for %.0f s, stopping\n", idle);
        s.stopping = true;
        s.wake();
      }
    }
  });
}

std::string ViewServer::url() const {
  std::string host = impl_->options.host;
  if (host == "0.0.0.0" || host.empty()) host = "127.0.0.1";
  if (host.find(':') != std::string::npos && host.front() != '[') host = "[" + host + "]";
  return "http://" + host + ":" + std::to_string(impl_->bound_port) + "/?token=" + impl_->token;
}

int ViewServer::port() const { return impl_->bound_port; }

void ViewServer::run() {
  Impl& s = *impl_;
  if (!s.context) listen();
  while (!s.stopping.load())
    if (lws_service(s.context, 0) < 0) break;
  // Stop every worker before the sockets go: lws_context_destroy closes each connection, whose
  // CLOSED callback joins its worker.
  s.stopping = true;
  for (Connection* c : s.connections) {
    std::lock_guard<std::mutex> lock(c->mutex);
    c->stop = true;
    c->wakeup.notify_all();
  }
  if (s.builder.joinable()) s.builder.join();
  if (s.histogram_thread.joinable()) s.histogram_thread.join();
  s.join_finished_jobs(true);
  lws_context_destroy(s.context);
  s.context = nullptr;
  if (s.signal_thread.joinable()) s.signal_thread.join();
}

void ViewServer::stop() {
  impl_->stopping = true;
  impl_->wake();
}

}  // namespace matryoshka

// The MPI layer: collective error agreement, ghost exchange, binary-swap compositing, reports.
#include "distributed/mpi_render.h"

#include <algorithm>
#include <climits>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>

#include <sys/resource.h>

#include "core/error.h"
#include "core/output_file.h"
#include "core/resource_usage.h"
#include "distributed/composite.h"
#include "distributed/ghost_file.h"
#include "distributed/partition.h"
#include "tree/tree_format.h"

namespace matryoshka {

namespace {

namespace fs = std::filesystem;

struct World {
  MPI_Comm comm;
  int rank = 0, size = 1;
  explicit World(MPI_Comm c) : comm(c) {
    MPI_Comm_rank(comm, &rank);
    MPI_Comm_size(comm, &size);
  }
};

// Every rank calls this at the same point with its failure (or none). When any rank failed, all
// throw: rank 0 with the lowest failing rank's message. Ranks that fail between two agreement
// points join the next one with their failure, so no rank is left waiting in a collective.
void agree(const World& w, const Error* failure) {
  constexpr int kMessage = 1024;
  int mine = failure ? w.rank : INT_MAX, first = INT_MAX;
  MPI_Allreduce(&mine, &first, 1, MPI_INT, MPI_MIN, w.comm);
  if (first == INT_MAX) return;
  char text[kMessage + 8] = {};
  int code = 1;
  if (w.rank == first) {
    std::snprintf(text, kMessage, "%s", failure->what());
    code = failure->exit_code();
  }
  MPI_Bcast(text, kMessage, MPI_CHAR, first, w.comm);
  MPI_Bcast(&code, 1, MPI_INT, first, w.comm);
  const std::string message = w.size > 1 ? "rank " + std::to_string(first) + ": " + text : std::string(text);
  throw DistributedError(message, code, w.rank == 0);
}

// Runs `f` and agrees on its outcome.
template <typename F>
void collectively(const World& w, F&& f) {
  try {
    f();
  } catch (const DistributedError&) {
    throw;
  } catch (const Error& e) {
    agree(w, &e);
  } catch (const std::bad_alloc&) {
    const Error e("out of memory", 1);
    agree(w, &e);
  } catch (const std::exception& e) {
    const Error error(e.what(), 1);
    agree(w, &error);
  }
  agree(w, nullptr);
}

// CPU seconds of this process, all threads: a rank's work even when ranks share cores (wall time
// then also counts the time a rank waited for one).
double cpu_seconds() {
  rusage u{};
  getrusage(RUSAGE_SELF, &u);
  return double(u.ru_utime.tv_sec + u.ru_stime.tv_sec) + 1e-6 * double(u.ru_utime.tv_usec + u.ru_stime.tv_usec);
}

int checked_count(uint64_t n, const char* what) {
  if (n > uint64_t(INT_MAX))
    throw Error(std::string(what) + ": " + std::to_string(n) + " elements in one MPI message, more than MPI's int counts allow", 2);
  return int(n);
}

// JSON strings from every rank, on rank 0.
std::vector<nlohmann::json> gather_json(const World& w, const nlohmann::json& mine) {
  const std::string text = mine.dump();
  int length = checked_count(text.size(), "report");
  std::vector<int> lengths(w.size), offsets(w.size);
  MPI_Gather(&length, 1, MPI_INT, lengths.data(), 1, MPI_INT, 0, w.comm);
  std::vector<char> all;
  if (w.rank == 0) {
    uint64_t total = 0;
    for (int r = 0; r < w.size; ++r) offsets[r] = int(total), total += uint64_t(lengths[r]);
    all.resize(total);
  }
  MPI_Gatherv(text.data(), length, MPI_CHAR, all.data(), lengths.data(), offsets.data(), MPI_CHAR, 0, w.comm);
  std::vector<nlohmann::json> out;
  if (w.rank == 0)
    for (int r = 0; r < w.size; ++r) out.push_back(nlohmann::json::parse(all.begin() + offsets[r], all.begin() + offsets[r] + lengths[r]));
  return out;
}

Partition read_partition(const World& w, const std::string& directory) {
  const std::string path = (fs::path(directory) / kPartitionFileName).string();
  std::ifstream in(path);
  if (!in)
    throw Error(path + ": no partition here; build one with 'mpirun -np " + std::to_string(w.size) +
                    " matryoshka-mpi preprocess VOLUME -o " + directory + "'",
                1);
  nlohmann::json j;
  try {
    j = nlohmann::json::parse(in);
  } catch (const nlohmann::json::exception& e) {
    throw Error(path + ": not valid JSON (" + e.what() + ")", 1);
  }
  Partition p = Partition::from_json(j, path);
  if (p.ranks != uint32_t(w.size))
    throw Error(path + ": built for " + std::to_string(p.ranks) + " ranks, but this run has " + std::to_string(w.size) +
                    "; run with 'mpirun -np " + std::to_string(p.ranks) + "' or preprocess again for " + std::to_string(w.size) +
                    " ranks",
                2);
  return p;
}

void check_partition_volume(const Partition& p, const Volume& v, const std::string& directory) {
  if (p.volume_fingerprint != v.fingerprint() || p.dims != v.dims() || p.brick_edge != v.grid().edge)
    throw Error(directory + "/" + kPartitionFileName + ": built from another volume (" + p.volume_name + ") than " + v.path(), 1);
}

}  // namespace

nlohmann::json preprocess_distributed(MPI_Comm comm, const std::string& volume_path, const std::string& directory,
                                      TreeBuildOptions options, const PartitionOptions& partitioning) {
  const World w(comm);
  const double start = now_seconds();
  std::unique_ptr<Volume> volume;
  Partition partition;
  // Active-cell weights: each rank counts every size-th brick that can hold active cells.
  std::vector<uint64_t> candidates, counts;
  uint64_t balance_bytes = 0;
  collectively(w, [&] {
    if (partitioning.balance != BalanceMode::cells && partitioning.isovalues.empty())
      throw Error(std::string("--balance ") + balance_mode_name(partitioning.balance) + " needs the isovalues to weigh (--balance-iso)", 2);
    for (double q : partitioning.isovalues)
      if (!std::isfinite(q)) throw Error("--balance-iso: isovalues must be finite numbers", 2);
    volume = std::make_unique<Volume>(volume_path);
    if (partitioning.balance != BalanceMode::active) return;
    // Its own reader, so that what the tree build touches below is this rank's bricks alone.
    const Volume counter(volume_path);
    candidates = bricks_meeting(counter, partitioning.isovalues);
    checked_count(candidates.size(), "active-cell counts");
    std::vector<uint64_t> mine;
    for (size_t i = size_t(w.rank); i < candidates.size(); i += size_t(w.size)) mine.push_back(candidates[i]);
    const std::vector<uint64_t> mine_counts = count_active_cells(counter, mine, partitioning.isovalues, options.show_progress && w.rank == 0);
    balance_bytes = counter.bytes_touched();
    counts.assign(candidates.size(), 0);
    for (size_t k = 0; k < mine.size(); ++k) counts[size_t(w.rank) + k * size_t(w.size)] = mine_counts[k];
  });
  if (partitioning.balance == BalanceMode::active)
    MPI_Allreduce(MPI_IN_PLACE, counts.data(), int(counts.size()), MPI_UINT64_T, MPI_SUM, comm);
  const double balance_seconds = now_seconds() - start;
  collectively(w, [&] {
    if (partitioning.balance == BalanceMode::cells) {
      partition = split_bricks(volume->grid(), uint32_t(w.size));
    } else {
      std::vector<uint64_t> weights;
      if (partitioning.balance == BalanceMode::ranges) {
        weights = range_weights(*volume, partitioning.isovalues);
      } else {
        weights.assign(volume->grid().brick_count(), 0);
        for (size_t i = 0; i < candidates.size(); ++i) weights[candidates[i]] = counts[i];
      }
      partition = split_bricks_weighted(volume->grid(), uint32_t(w.size), weights);
      partition.balance = balance_mode_name(partitioning.balance);
      partition.balance_isovalues = partitioning.isovalues;
    }
    partition.volume_name = fs::path(volume_path).filename().string();
    partition.volume_fingerprint = volume->fingerprint();
    partition.tree_variant = tree_variant_name(options.variant);
    if (w.rank == 0) {
      fs::create_directories(directory);
      // An old partition must not describe the files this run replaces: it reappears only when all is written.
      fs::remove(fs::path(directory) / kPartitionFileName);
    }
  });
  const uint32_t me = uint32_t(w.rank);
  // This rank's bricks only: anything else would throw.
  auto fence = std::make_shared<BrickFence>();
  fence->owned = partition.brick_flags(volume->grid(), me);
  fence->owner = "rank " + std::to_string(me) + "'s block";
  volume->set_fence(fence);
  std::vector<uint32_t> owner(volume->grid().brick_count());
  for (uint32_t r = 0; r < partition.ranks; ++r) {
    const BrickBox& b = partition.blocks[r];
    for (uint64_t z = b.low[2]; z < b.high[2]; ++z)
      for (uint64_t y = b.low[1]; y < b.high[1]; ++y)
        for (uint64_t x = b.low[0]; x < b.high[0]; ++x) owner[volume->grid().index(x, y, z)] = r;
  }
  TreeBuildReport report;
  std::vector<char> outgoing;
  std::vector<int> send_counts(w.size, 0), send_offsets(w.size, 0);
  // The default budget is a share of the node's memory: ranks on one node divide it.
  if (options.memory_budget == 0) {
    MPI_Comm node;
    MPI_Comm_split_type(comm, MPI_COMM_TYPE_SHARED, w.rank, MPI_INFO_NULL, &node);
    int local = 1;
    MPI_Comm_size(node, &local);
    MPI_Comm_free(&node);
    options.memory_budget = default_memory_budget() / uint64_t(std::max(1, local));
  }
  collectively(w, [&] {
    options.bricks = fence->owned;
    options.show_progress = options.show_progress && w.rank == 0;
    report = build_tree(*volume, (fs::path(directory) / block_tree_name(me)).string(), options);
    // The ghost voxels this rank's bricks hold for every other block, in that block's part order.
    for (uint32_t s = 0; s < partition.ranks; ++s) {
      if (s == me) continue;
      const uint64_t before = outgoing.size();
      for (const GhostPart& part : ghost_parts(volume->grid(), partition.blocks[s])) {
        if (owner[part.brick] != me) continue;
        const std::vector<uint8_t> voxels = extract_ghost_part(*volume, part);
        outgoing.insert(outgoing.end(), voxels.begin(), voxels.end());
      }
      send_offsets[s] = checked_count(before, "ghost exchange");
      send_counts[s] = checked_count(outgoing.size() - before, "ghost exchange");
    }
    checked_count(outgoing.size(), "ghost exchange");
  });
  std::vector<int> receive_counts(w.size), receive_offsets(w.size);
  MPI_Alltoall(send_counts.data(), 1, MPI_INT, receive_counts.data(), 1, MPI_INT, comm);
  uint64_t total = 0;
  for (int r = 0; r < w.size; ++r) receive_offsets[r] = int(total), total += uint64_t(receive_counts[r]);
  std::vector<char> incoming(std::max<uint64_t>(1, total));
  MPI_Alltoallv(outgoing.data(), send_counts.data(), send_offsets.data(), MPI_CHAR, incoming.data(), receive_counts.data(),
                receive_offsets.data(), MPI_CHAR, comm);
  collectively(w, [&] {
    const std::vector<GhostPart> parts = ghost_parts(volume->grid(), partition.blocks[me]);
    const uint32_t vs = voxel_size(volume->type());
    std::vector<uint64_t> cursor(w.size);
    for (int r = 0; r < w.size; ++r) cursor[r] = uint64_t(receive_offsets[r]);
    std::vector<std::vector<uint8_t>> voxels;
    for (const GhostPart& part : parts) {
      const uint32_t from = owner[part.brick];
      const uint64_t n = part.voxels() * vs;
      if (cursor[from] + n > uint64_t(receive_offsets[from]) + uint64_t(receive_counts[from]))
        fail(directory, "internal: rank " + std::to_string(from) + " sent too few ghost voxels");
      voxels.emplace_back(incoming.begin() + cursor[from], incoming.begin() + cursor[from] + n);
      cursor[from] += n;
    }
    write_ghost_file((fs::path(directory) / block_ghost_name(me)).string(), me, *volume, parts, voxels);
  });
  nlohmann::json mine = report.to_json();
  mine["rank"] = me;
  mine["block_cells"] = partition.cell_count(me);
  mine["bytes_touched"] = volume->bytes_touched();
  mine["bricks_touched"] = volume->bricks_touched();
  mine["ghost_bytes_sent"] = outgoing.size();
  mine["balance_seconds"] = balance_seconds;
  mine["balance_bytes_touched"] = balance_bytes;
  const std::vector<nlohmann::json> ranks = gather_json(w, mine);
  nlohmann::json result = nlohmann::json::object();
  collectively(w, [&] {
    if (w.rank != 0) return;
    nlohmann::json p = partition.to_json();
    for (uint32_t r = 0; r < partition.ranks; ++r) {
      p["blocks"][r]["records"] = ranks.at(r).at("records");
      p["blocks"][r]["tree_bytes"] = ranks.at(r).at("bytes");
    }
    OutputFile out((fs::path(directory) / kPartitionFileName).string());
    const std::string text = p.dump(2) + "\n";
    out.append(text.data(), text.size());
    out.commit();
    result = {{"directory", directory}, {"volume", volume_path}, {"ranks", partition.ranks}, {"partition", p},
              {"per_rank", ranks}, {"seconds", now_seconds() - start}};
  });
  return result;
}

nlohmann::json render_distributed(MPI_Comm comm, RenderJob job, const DistributedRenderOptions& options) {
  const World w(comm);
  const uint32_t me = uint32_t(w.rank);
  Partition partition;
  std::unique_ptr<RenderSession> session;
  std::shared_ptr<Volume> volume;
  collectively(w, [&] {
    if (job.scene.renderer != RendererKind::matryoshka)
      throw Error("matryoshka-mpi renders with the Matryoshka renderer only (--renderer reference and raycast walk every cell)", 2);
    // Levels of detail are built for the whole volume, not per block: always level 0.
    job.scene.lod.mode = LodMode::off;
    partition = read_partition(w, options.directory);
    volume = std::make_shared<Volume>(job.scene.volume_path);
    check_partition_volume(partition, *volume, options.directory);
    const std::string tree_path = (fs::path(options.directory) / block_tree_name(me)).string();
    if (!fs::exists(tree_path)) fail(tree_path, "block " + std::to_string(me) + "'s tree is missing (preprocess again)");
    volume->set_fence(read_ghost_file((fs::path(options.directory) / block_ghost_name(me)).string(), me, *volume, partition));
    auto tree = std::make_shared<const IntervalTree>(tree_path);
    job.scene.tree_path = tree_path;
    session = std::make_unique<RenderSession>(job.scene, volume, tree);
  });
  if (w.rank != 0) job.png_path.clear(), job.depth_path.clear();
  struct FrameCost {
    double render = 0, render_cpu = 0, wait = 0, composite = 0;
    uint64_t bytes_sent = 0;
  };
  std::vector<FrameCost> costs;
  Image result, scratch;
  // CPU time between the end of one frame's compositing and the next frame's hook: its render
  // (the first frame's also holds the query and layers, when the session makes them lazily).
  double cpu_mark = 0;
  job.after_render = [&](uint32_t, FrameResult& f) {
    FrameCost cost;
    cost.render = f.seconds;
    cost.render_cpu = cpu_seconds() - cpu_mark;
    double t = now_seconds();
    agree(w, nullptr);  // every rank rendered its block (a failed one joins here with its error)
    cost.wait = now_seconds() - t;
    t = now_seconds();
    const uint64_t pixels = uint64_t(f.image.width) * f.image.height;
    checked_count(4 * pixels, "image");
    const CompositePlan plan = composite_plan(partition.order(f.camera.dir), me, pixels);
    const float threshold = job.scene.opaque_threshold;
    float* rgba = f.image.rgba.data();
    double* depth = f.image.depth.data();
    scratch.rgba.resize(4 * pixels);
    scratch.depth.resize(pixels);
    for (const SwapStep& s : plan.steps) {
      const int partner = int(s.partner);
      if (s.kind == SwapStep::send_all) {
        MPI_Send(rgba, int(4 * pixels), MPI_FLOAT, partner, 1, comm);
        MPI_Send(depth, int(pixels), MPI_DOUBLE, partner, 2, comm);
        cost.bytes_sent += pixels * (4 * sizeof(float) + sizeof(double));
        continue;
      }
      const PixelRange keep = s.keep;
      if (s.kind == SwapStep::receive_all) {
        MPI_Recv(scratch.rgba.data(), int(4 * pixels), MPI_FLOAT, partner, 1, comm, MPI_STATUS_IGNORE);
        MPI_Recv(scratch.depth.data(), int(pixels), MPI_DOUBLE, partner, 2, comm, MPI_STATUS_IGNORE);
      } else {
        MPI_Sendrecv(rgba + 4 * s.send.begin, int(4 * s.send.size()), MPI_FLOAT, partner, 3, scratch.rgba.data(),
                     int(4 * keep.size()), MPI_FLOAT, partner, 3, comm, MPI_STATUS_IGNORE);
        MPI_Sendrecv(depth + s.send.begin, int(s.send.size()), MPI_DOUBLE, partner, 4, scratch.depth.data(), int(keep.size()),
                     MPI_DOUBLE, partner, 4, comm, MPI_STATUS_IGNORE);
        cost.bytes_sent += s.send.size() * (4 * sizeof(float) + sizeof(double));
      }
      float* mine_rgba = rgba + 4 * keep.begin;
      double* mine_depth = depth + keep.begin;
      if (s.partner_in_front)
        composite_over(scratch.rgba.data(), scratch.depth.data(), mine_rgba, mine_depth, keep.size(), threshold);
      else
        composite_under(mine_rgba, mine_depth, scratch.rgba.data(), scratch.depth.data(), keep.size(), threshold);
    }
    // Rank 0 gathers the finished pieces into the frame it reports and writes.
    const PixelRange piece = plan.has_result ? plan.result : PixelRange{};
    std::vector<int> counts(w.size), offsets(w.size);
    const int begin = int(piece.begin), count = int(piece.size());
    std::vector<int> begins(w.size);
    MPI_Gather(&count, 1, MPI_INT, counts.data(), 1, MPI_INT, 0, comm);
    MPI_Gather(&begin, 1, MPI_INT, begins.data(), 1, MPI_INT, 0, comm);
    if (w.rank == 0) {
      result.width = f.image.width;
      result.height = f.image.height;
      result.rgba.resize(4 * pixels);
      result.depth.resize(pixels);
    }
    std::vector<int> counts4(w.size), offsets4(w.size);
    for (int r = 0; r < w.size; ++r) counts4[r] = 4 * counts[r], offsets4[r] = 4 * begins[r];
    MPI_Gatherv(rgba + 4 * piece.begin, 4 * count, MPI_FLOAT, result.rgba.data(), counts4.data(), offsets4.data(), MPI_FLOAT, 0,
                comm);
    MPI_Gatherv(depth + piece.begin, count, MPI_DOUBLE, result.depth.data(), counts.data(), begins.data(), MPI_DOUBLE, 0, comm);
    if (w.rank != 0) cost.bytes_sent += piece.size() * (4 * sizeof(float) + sizeof(double));
    if (w.rank == 0) {
      std::swap(result.rgba, f.image.rgba);
      std::swap(result.depth, f.image.depth);
    }
    cost.composite = now_seconds() - t;
    costs.push_back(cost);
    cpu_mark = cpu_seconds();
  };
  nlohmann::json report;
  try {
    cpu_mark = cpu_seconds();
    report = run_render_job(*session, job);
  } catch (const DistributedError&) {
    throw;
  } catch (const Error& e) {
    agree(w, &e);
  } catch (const std::exception& e) {
    const Error error(e.what(), 1);
    agree(w, &error);
  }
  agree(w, nullptr);

  // Per-rank figures, gathered on rank 0.
  nlohmann::json mine;
  uint64_t active = 0;
  for (uint64_t a : session->active_cells()) active += a;
  std::vector<double> render_seconds, render_cpu_seconds, compositing_seconds, wait_seconds;
  std::vector<uint64_t> bytes_sent;
  for (const FrameCost& c : costs) {
    render_seconds.push_back(c.render);
    render_cpu_seconds.push_back(c.render_cpu);
    compositing_seconds.push_back(c.composite);
    wait_seconds.push_back(c.wait);
    bytes_sent.push_back(c.bytes_sent);
  }
  auto median = [](std::vector<double> v) {
    if (v.empty()) return 0.0;
    std::sort(v.begin(), v.end());
    return v.size() % 2 ? v[v.size() / 2] : 0.5 * (v[v.size() / 2 - 1] + v[v.size() / 2]);
  };
  const Volume& v = session->volume();
  mine = {{"rank", me},
          {"brick_low", partition.blocks[me].low},
          {"brick_high", partition.blocks[me].high},
          {"block_cells", partition.cell_count(me)},
          {"active_cells", active},
          {"active_cells_per_surface", session->active_cells()},
          {"bytes_touched", v.bytes_touched()},
          {"bricks_touched", v.bricks_touched()},
          {"query_seconds", session->query_seconds()},
          {"layer_seconds", session->layer_seconds()},
          {"render_seconds", median(render_seconds)},
          {"render_seconds_per_frame", render_seconds},
          {"render_cpu_seconds", median(render_cpu_seconds)},
          {"render_cpu_seconds_per_frame", render_cpu_seconds},
          {"wait_seconds_per_frame", wait_seconds},
          {"compositing_seconds_per_frame", compositing_seconds},
          {"bytes_sent_per_frame", bytes_sent}};
  if (options.brick_lists) mine["touched_bricks"] = v.touched_bricks();
  const std::vector<nlohmann::json> ranks = gather_json(w, mine);
  if (w.rank != 0) return nlohmann::json::object();

  // Totals over ranks replace rank 0's own figures; frames get the compositing costs.
  uint64_t total_active = 0, bytes_touched = 0, bricks_touched = 0;
  std::vector<uint64_t> per_surface(job.scene.surfaces.size(), 0);
  double render_sum = 0, render_max = 0;
  for (const auto& r : ranks) {
    total_active += r["active_cells"].get<uint64_t>();
    bytes_touched += r["bytes_touched"].get<uint64_t>();
    bricks_touched += r["bricks_touched"].get<uint64_t>();
    for (size_t s = 0; s < per_surface.size(); ++s) per_surface[s] += r["active_cells_per_surface"][s].get<uint64_t>();
    render_sum += r["render_seconds"].get<double>();
    render_max = std::max(render_max, r["render_seconds"].get<double>());
  }
  std::vector<double> frame_seconds;
  for (size_t k = 0; k < report["frames"].size(); ++k) {
    double slowest = 0, compositing = 0;
    uint64_t sent = 0;
    for (const auto& r : ranks) {
      slowest = std::max(slowest, r["render_seconds_per_frame"][k].get<double>());
      compositing = std::max(compositing, r["compositing_seconds_per_frame"][k].get<double>());
      sent += r["bytes_sent_per_frame"][k].get<uint64_t>();
    }
    auto& frame = report["frames"][k];
    frame["render_seconds"] = frame["seconds"];
    frame["render_seconds_max"] = slowest;
    frame["compositing_seconds"] = compositing;
    frame["bytes_sent"] = sent;
    // Wall time of the frame: the slowest block, then the compositing.
    frame["seconds"] = slowest + compositing;
    frame_seconds.push_back(slowest + compositing);
  }
  report["seconds_per_frame"] = median(frame_seconds);
  report["active_cells"] = total_active;
  report["active_cells_per_surface"] = per_surface;
  report["bytes_touched"] = bytes_touched;
  report["bricks_touched"] = bricks_touched;
  report["active_cell_voxel_bytes"] = total_active * 8 * voxel_size(v.type());
  report["tree"] = options.directory;
  report["distributed"] = {{"ranks", w.size},
                           {"partition", options.directory},
                           {"compositing", "binary swap (fold to a power of two first)"},
                           {"load_imbalance", render_sum > 0 ? render_max / (render_sum / w.size) : 1.0}};
  report["ranks"] = ranks;
  return report;
}

}  // namespace matryoshka

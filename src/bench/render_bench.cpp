#include "bench/render_bench.h"

#include <cstdio>
#include <filesystem>

#include "bench/bench_util.h"
#include "bench/mesh_peer.h"
#include "core/error.h"
#include "core/parallel.h"
#include "core/resource_usage.h"
#include "render/render_session.h"
#include "tree/tree_build.h"

namespace matryoshka {

std::vector<CameraSpec> generic_views(uint32_t count, uint32_t size) {
  std::vector<CameraSpec> views;
  for (uint32_t k = 0; k < count; ++k) {
    CameraSpec c;
    c.azimuth = 23 + 360.0 * k / count;  // never a multiple of 45
    c.elevation = (k % 2 ? -1 : 1) * (17 + 11 * (k % 3));
    c.width = c.height = size;
    views.push_back(c);
  }
  return views;
}

namespace {

struct Timing {
  double seconds_per_frame = 0;
  FrameStats stats;
  std::vector<double> per_view;
};

Timing time_frames(RenderSession& session, const std::vector<CameraSpec>& views, int repeats) {
  Timing t;
  FrameResult frame;
  session.render(views[0], frame);  // first touch of the data, not timed
  double sum = 0;
  for (const CameraSpec& v : views) {
    std::vector<double> runs;
    for (int r = 0; r < repeats; ++r) {
      session.render(v, frame);
      runs.push_back(frame.seconds);
    }
    t.per_view.push_back(median_of(runs));
    sum += t.per_view.back();
    t.stats.add(frame.stats);
  }
  t.seconds_per_frame = sum / double(views.size());
  return t;
}

}  // namespace

nlohmann::json run_render_bench(const RenderBenchOptions& o) {
  ThreadLimit limit(o.threads);
  const std::string volume_path = ensure_volume_file(o.volume, o.scratch_directory);
  std::string tree_path = o.tree.empty() ? default_tree_for_volume(volume_path) : o.tree;
  if (!std::filesystem::exists(tree_path)) {
    std::filesystem::create_directories(o.scratch_directory);
    tree_path = (std::filesystem::path(o.scratch_directory) / (std::filesystem::path(volume_path).stem().string() + ".tree")).string();
    Volume volume(volume_path);
    build_tree(volume, tree_path, TreeBuildOptions{});
  }
  const std::vector<CameraSpec> views = generic_views(o.views, o.size);
  nlohmann::json report = {{"benchmark", "render"}, {"machine", machine_facts()}, {"volume", o.volume},
                           {"size", o.size}, {"views", o.views}, {"repeats", o.repeats},
                           {"table2", nlohmann::json::array()}, {"table3", nullptr}};
  Table t2({"isovalue", "active cells", "matryoshka ms/frame", "raycast ms/frame", "speedup", "isovalue change ms",
            "first frame / steady", "cells visited", "culled", "pixels intersected"});
  auto scene_for = [&](std::vector<Surface> surfaces, RendererKind kind) {
    Scene s;
    s.volume_path = volume_path;
    s.tree_path = tree_path;
    s.surfaces = std::move(surfaces);
    s.renderer = kind;
    s.camera = views[0];
    return s;
  };
  // One open session, as an interactive user has: the isovalue change is query + layers + a frame.
  RenderSession session(scene_for({Surface{o.isovalues.empty() ? 0.0 : o.isovalues.back(), {0.9f, 0.8f, 0.6f}, 1.0f}},
                                  RendererKind::matryoshka));
  // The frame buffers outlive an isovalue change, as in the viewer: the first frame after each
  // query below (the first isovalue's too) draws into buffers a frame has already used. The
  // session's very first frame, into fresh buffers, is reported on its own: on this VM the page
  // faults of a fresh 512^2 frame (6 MB) cost about as much again as the frame.
  FrameResult first;
  session.render(views[0], first);
  report["session_first_frame_seconds"] = first.seconds;
  // The mesh peer, on its own views (ours matched to them), back to back with ours.
  std::string peer_script, peer_raw, peer_note;
  if (o.use_peer) {
    peer_script = find_mesh_peer(o.peer);
    if (peer_script.empty()) {
      peer_note = "the mesh peer is not here (" + (o.peer.empty() ? std::string("../shared/peers/embree") : o.peer) +
                  "/compare.sh); its comparison is skipped";
    } else {
      try {
        peer_raw = write_raw_for_peer(session.volume(), volume_path, o.scratch_directory);
      } catch (const Error& e) {
        peer_note = std::string("the mesh peer is skipped: ") + e.what();
        peer_script.clear();
      }
    }
  }
  const std::vector<CameraSpec> peer_views = mesh_peer_views(o.peer_views, o.size);
  Table tp({"isovalue", "matryoshka ms/frame", "peer ms/frame", "ratio (median)", "ratio per round", "isovalue change ms",
             "peer extract+BVH+frame ms", "peer triangles"});
  nlohmann::json peer_rows = nlohmann::json::array();
  // Rounds of ours and the peer alternately (ours, peer, ours, ..., ours), each round's ratio
  // taken against ours just before and just after its peer run: this VM's speed drifts, ours
  // more than the peer's (by up to 15% between runs minutes apart), so one pair of runs can be
  // that far off; the median of the rounds' ratios is what the report gives.
  struct PeerRounds {
    MeshPeerResult last;                       // the last run's full report
    std::vector<double> ours, peer;            // per round (none: the peer did not run)
    std::vector<double> change;                // per round: the peer's extract + BVH + first frame
    double ours_first = 0, ours_last = 0;      // ours before the first peer run and after the last
    bool available() const { return !ours.empty(); }
    double ratio(size_t r) const { return ours[r] / peer[r]; }
    double ours_median() const { return median_of(ours); }
    double peer_median() const { return median_of(peer); }
    double median_ratio() const {
      std::vector<double> ratios;
      for (size_t r = 0; r < ours.size(); ++r) ratios.push_back(ratio(r));
      return median_of(ratios);
    }
  };
  auto peer_rounds = [&](RenderSession& ours_session, double q) -> PeerRounds {
    PeerRounds pr;
    if (peer_script.empty()) return pr;
    double before = time_frames(ours_session, peer_views, o.repeats).seconds_per_frame;
    pr.ours_first = before;
    for (int round = 0; round < o.peer_rounds; ++round) {
      MeshPeerResult peer = run_mesh_peer(peer_script, peer_raw, ours_session.volume(), q, o.size, o.peer_views);
      if (!peer.available) {
        peer_note = peer.note;
        peer_script.clear();
        return PeerRounds{};
      }
      const double after = time_frames(ours_session, peer_views, o.repeats).seconds_per_frame;
      const double ours = 0.5 * (before + after);
      pr.ours.push_back(ours);
      pr.peer.push_back(peer.seconds_per_frame);
      pr.change.push_back(peer.extract_seconds + peer.bvh_seconds + peer.first_frame_seconds);
      pr.last = std::move(peer);
      before = after;
    }
    pr.ours_last = before;
    return pr;
  };
  auto rounds_json = [](const PeerRounds& pr) {
    nlohmann::json rounds = nlohmann::json::array();
    for (size_t r = 0; r < pr.ours.size(); ++r)
      rounds.push_back({{"seconds_per_frame", pr.ours[r]}, {"peer_seconds_per_frame", pr.peer[r]}, {"ratio", pr.ratio(r)}});
    return rounds;
  };
  auto ratios_text = [](const PeerRounds& pr) {
    std::string text;
    for (size_t r = 0; r < pr.ours.size(); ++r) text += (text.empty() ? "" : " ") + format_number(pr.ratio(r), 2);
    return text;
  };
  auto compare_with_peer = [&](double q, double change_seconds, nlohmann::json& row) {
    const PeerRounds pr = peer_rounds(session, q);
    if (!pr.available()) return;
    const MeshPeerResult& peer = pr.last;
    const double ours = pr.ours_median(), peer_seconds = pr.peer_median(), ratio = pr.median_ratio();
    const double peer_change = median_of(pr.change);
    nlohmann::json p = {{"isovalue", q}, {"seconds_per_frame", ours}, {"seconds_per_frame_before", pr.ours_first},
                        {"seconds_per_frame_after", pr.ours_last}, {"peer_seconds_per_frame", peer_seconds},
                        {"ratio_to_peer", ratio}, {"isovalue_change_seconds", change_seconds},
                        {"peer_isovalue_change_seconds", peer_change}, {"peer_triangles", peer.triangles},
                        {"peer_bvh_bytes", peer.bvh_bytes}, {"peer", peer.report}, {"rounds", rounds_json(pr)}};
    row["mesh_peer"] = p;
    peer_rows.push_back(p);
    tp.add({format_number(q, 2), format_number(1000 * ours, 2), format_number(1000 * peer_seconds, 2),
            format_number(ratio, 2) + "x", ratios_text(pr), format_number(1000 * change_seconds, 1),
            format_number(1000 * peer_change, 1), std::to_string(peer.triangles)});
  };
  // The first frame after a query is timed against the same view's steady frames.
  for (double q : o.isovalues) {
    const std::vector<Surface> surfaces = {Surface{q, {0.9f, 0.8f, 0.6f}, 1.0f}};
    const double change_start = now_seconds();
    session.set_surfaces(surfaces);
    session.render(views[1 % views.size()], first);
    const double change = now_seconds() - change_start;
    const Timing m = time_frames(session, views, o.repeats);
    const double steady_same_view = m.per_view[1 % views.size()];
    nlohmann::json row = {{"isovalue", q}, {"active_cells", session.active_cells()[0]},
                          {"seconds_per_frame", m.seconds_per_frame}, {"per_view_seconds", m.per_view},
                          {"isovalue_change_seconds", change}, {"query_seconds", session.query_seconds()},
                          {"first_frame_seconds", first.seconds}, {"steady_frame_seconds_same_view", steady_same_view},
                          {"first_frame_over_steady", steady_same_view > 0 ? first.seconds / steady_same_view : 0.0},
                          {"layer_seconds", session.layer_seconds()}, {"layer_bytes", session.layer_bytes()},
                          {"layer_bytes_per_active_cell", session.active_cells()[0] ? double(session.layer_bytes()) / double(session.active_cells()[0]) : 0.0},
                          {"cells_visited", m.stats.cells_visited}, {"cells_culled", m.stats.cells_culled},
                          {"block_entries_skipped", m.stats.block_entries_skipped},
                          {"pixels_intersected", m.stats.pixels_intersected}, {"hits", m.stats.hits}};
    std::string baseline = "-", ratio = "-";
    if (o.baseline) {
      RenderSession raycast(scene_for(surfaces, RendererKind::raycast));
      const Timing r = time_frames(raycast, views, o.repeats);
      row["raycast_seconds_per_frame"] = r.seconds_per_frame;
      row["speedup_vs_raycast"] = r.seconds_per_frame / m.seconds_per_frame;
      baseline = format_number(1000 * r.seconds_per_frame, 2);
      ratio = format_number(r.seconds_per_frame / m.seconds_per_frame, 2) + "x";
    }
    compare_with_peer(q, change, row);
    report["table2"].push_back(row);
    t2.add({format_number(q, 2), std::to_string(session.active_cells()[0]), format_number(1000 * m.seconds_per_frame, 2),
            baseline, ratio, format_number(1000 * change, 1),
            format_number(1000 * first.seconds, 1) + " / " + format_number(1000 * steady_same_view, 1) + " ms",
            std::to_string(m.stats.cells_visited / views.size()),
            std::to_string(m.stats.cells_culled / views.size()), std::to_string(m.stats.pixels_intersected / views.size())});
  }
  std::printf("Table 2: opaque isosurfaces one at a time, %ux%u, mean over %u generic views (median of %d frames each)\n%s",
              o.size, o.size, o.views, o.repeats, t2.str().c_str());
  std::printf("(first frame: after each query, into buffers kept, as in the viewer; the session's first frame, "
              "into fresh buffers: %.1f ms)\n", 1000 * report["session_first_frame_seconds"].get<double>());
  if (!peer_rows.empty()) {
    std::printf("\nAgainst the mesh peer (flying edges + Embree), %ux%u, its %u views (elevation 25), %d round%s of ours and "
                "the peer back to back\n%s",
                o.size, o.size, o.peer_views, o.peer_rounds, o.peer_rounds == 1 ? "" : "s", tp.str().c_str());
  }
  if (!peer_note.empty()) std::printf("\nmesh peer: %s\n", peer_note.c_str());
  report["mesh_peer"] = {{"rows", peer_rows}, {"note", peer_note}, {"views", o.peer_views}, {"rounds", o.peer_rounds}};
  if (!o.multi.empty()) {
    RenderSession session(scene_for(o.multi, RendererKind::matryoshka));
    const Timing m = time_frames(session, views, o.repeats);
    nlohmann::json surfaces = nlohmann::json::array();
    std::string label;
    for (const Surface& s : o.multi) {
      surfaces.push_back({{"isovalue", s.isovalue}, {"opacity", s.opacity}});
      label += (label.empty() ? "" : ", ") + format_number(s.isovalue, 1) + "/" + format_number(100 * s.opacity, 0) + "%";
    }
    nlohmann::json t3 = {{"surfaces", surfaces}, {"seconds_per_frame", m.seconds_per_frame}, {"active_cells", session.active_cells()}};
    std::string baseline = "-", ratio = "-";
    if (o.baseline) {
      RenderSession raycast(scene_for(o.multi, RendererKind::raycast));
      const Timing r = time_frames(raycast, views, o.repeats);
      t3["raycast_seconds_per_frame"] = r.seconds_per_frame;
      t3["speedup_vs_raycast"] = r.seconds_per_frame / m.seconds_per_frame;
      baseline = format_number(1000 * r.seconds_per_frame, 2);
      ratio = format_number(r.seconds_per_frame / m.seconds_per_frame, 2) + "x";
    }
    if (!peer_script.empty()) {
      // The yardstick: the translucent scene against the peer's opaque frame of the first
      // surface, in rounds of their own (back to back, as above).
      const PeerRounds pr = peer_rounds(session, o.multi[0].isovalue);
      if (pr.available()) {
        const double ours = pr.ours_median(), peer_seconds = pr.peer_median(), ratio = pr.median_ratio();
        t3["peer_views_seconds_per_frame"] = ours;
        t3["peer_seconds_per_frame"] = peer_seconds;
        t3["ratio_to_peer_opaque_first_surface"] = ratio;
        t3["peer_rounds"] = rounds_json(pr);
        std::printf("\nTable 3 scene on the peer's views: %.2f ms/frame, %.2fx the peer's opaque frame of isovalue %g "
                    "(%.2f ms; median of %zu rounds: %s)\n",
                    1000 * ours, ratio, o.multi[0].isovalue, 1000 * peer_seconds, pr.ours.size(), ratios_text(pr).c_str());
      }
    }
    report["table3"] = t3;
    Table t({"isovalues / opacities", "matryoshka ms/frame", "raycast ms/frame", "speedup"});
    t.add({label, format_number(1000 * m.seconds_per_frame, 2), baseline, ratio});
    std::printf("\nTable 3: several surfaces with opacities in one frame\n%s", t.str().c_str());
  }
  return report;
}

}  // namespace matryoshka

// The scale benchmark: a driver of child processes. It never opens the volume or the tree itself
// (so its own memory stays out of the measurement); it only runs the CLI under the cap, reads
// the children's JSON, and compares the PNG and depth files of capped and uncapped renders.
//
// Before each step the page cache of the files it reads is dropped, so the step pulls its input
// through its own cgroup (page cache charged to the cgroup that first touches it) and the cap
// covers the step's reads as well as its heap.
#include "bench/scale_bench.h"

#include <png.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cstdio>
#include <cstring>
#include <filesystem>
#include <cctype>
#include <functional>
#include <fstream>
#include <random>
#include <sstream>

#include "bench/bench_util.h"
#include "core/error.h"
#include "core/memory_cap.h"
#include "core/resource_usage.h"
#include "generate/procedural.h"
#include "tree/tree_format.h"

namespace matryoshka {

namespace {

namespace fs = std::filesystem;

// Two surfaces of each field, in u8 steps: for noise a mid-level sheet and a higher one that is
// mostly tubes; for the analytic fields two nested shells.
std::vector<double> default_isovalues(Field field) {
  switch (field) {
    case Field::noise: return {64, 112};
    case Field::sphere: return {128, 192};
    case Field::torus: return {128, 192};
    case Field::marschner_lobb: return {128, 96};
  }
  return {128, 192};
}

std::string self_executable() {
  std::error_code ec;
  const fs::path p = fs::read_symlink("/proc/self/exe", ec);
  if (ec) throw Error("bench scale: cannot resolve /proc/self/exe: " + ec.message());
  return p.string();
}

std::string slurp(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  std::stringstream s;
  s << in.rdbuf();
  return s.str();
}

uint64_t file_bytes(const std::string& path) {
  std::error_code ec;
  const uint64_t n = fs::file_size(path, ec);
  return ec ? 0 : n;
}

// Bytes the files occupy on disk (allocated blocks: the tree file is written sparse-then-filled).
uint64_t disk_bytes(const std::string& path) {
  struct stat st;
  if (::stat(path.c_str(), &st) != 0) return 0;
  return uint64_t(st.st_blocks) * 512;
}

std::string last_line(const std::string& text) {
  std::string t = text;
  while (!t.empty() && (t.back() == '\n' || t.back() == '\r')) t.pop_back();
  const size_t at = t.find_last_of('\n');
  return at == std::string::npos ? t : t.substr(at + 1);
}

std::string mib(uint64_t bytes) { return format_number(double(bytes) / double(1 << 20), 1); }
std::string mb(uint64_t bytes) { return format_number(double(bytes) / 1e6, 1); }

struct Step {
  std::string name;
  std::vector<std::string> args;     // after the executable
  std::vector<std::string> inputs;   // page cache dropped before the run
  std::vector<std::string> outputs;  // disk use reported
  bool json_stdout = false;
};

struct StepOutcome {
  MemoryCapResult run;
  nlohmann::json child;  // the child's --json report (null when none)
  std::string stderr_text;
};

class Runner {
 public:
  Runner(std::string executable, std::string directory) : exe_(std::move(executable)), dir_(std::move(directory)) {}

  StepOutcome run(const Step& step, uint64_t limit, const std::string& label) {
    std::string tag = label;
    for (char& c : tag)
      if (!std::isalnum(static_cast<unsigned char>(c)) && c != '.' && c != '-') c = '_';
    for (const std::string& f : step.inputs) drop_page_cache(f);
    MemoryCapOptions o;
    o.limit_bytes = limit;
    o.allow_uncapped = true;
    o.stdout_path = dir_ + "/" + tag + ".stdout";
    o.stderr_path = dir_ + "/" + tag + ".stderr";
    std::vector<std::string> argv{exe_};
    argv.insert(argv.end(), step.args.begin(), step.args.end());
    StepOutcome out;
    out.run = run_with_memory_cap(argv, o);
    out.stderr_text = slurp(o.stderr_path);
    if (step.json_stdout && out.run.succeeded()) {
      try {
        out.child = nlohmann::json::parse(slurp(o.stdout_path));
      } catch (const std::exception&) {
        out.child = nullptr;
      }
    }
    std::error_code ec;
    fs::remove(o.stdout_path, ec);
    if (out.run.succeeded()) fs::remove(o.stderr_path, ec);
    return out;
  }

 private:
  std::string exe_, dir_;
};

// Decodes a PNG to 8-bit RGBA; empty on failure.
std::vector<uint8_t> read_png_rgba(const std::string& path, uint32_t& width, uint32_t& height) {
  png_image image;
  std::memset(&image, 0, sizeof image);
  image.version = PNG_IMAGE_VERSION;
  if (!png_image_begin_read_from_file(&image, path.c_str())) return {};
  image.format = PNG_FORMAT_RGBA;
  std::vector<uint8_t> pixels(PNG_IMAGE_SIZE(image));
  if (!png_image_finish_read(&image, nullptr, pixels.data(), 0, nullptr)) {
    png_image_free(&image);
    return {};
  }
  width = image.width;
  height = image.height;
  return pixels;
}

// Pixels whose RGBA differ (or -1 when the images cannot be compared).
int64_t differing_pixels(const std::string& a, const std::string& b) {
  uint32_t wa = 0, ha = 0, wb = 0, hb = 0;
  const auto pa = read_png_rgba(a, wa, ha), pb = read_png_rgba(b, wb, hb);
  if (pa.empty() || pb.empty() || wa != wb || ha != hb) return -1;
  int64_t n = 0;
  for (size_t i = 0; i < pa.size(); i += 4)
    if (std::memcmp(&pa[i], &pb[i], 4) != 0) ++n;
  return n;
}

class ScratchRoot {
 public:
  explicit ScratchRoot(const std::string& keep) : keep_(!keep.empty()) {
    if (keep_) {
      path_ = keep;
    } else {
      std::random_device device;
      path_ = (fs::temp_directory_path() / ("matryoshka-scale-" + std::to_string(::getpid()) + "-" + std::to_string(device()))).string();
    }
    fs::create_directories(path_);
  }
  ~ScratchRoot() {
    if (!keep_) {
      std::error_code ec;
      fs::remove_all(path_, ec);
    }
  }
  const std::string& path() const { return path_; }
  bool kept() const { return keep_; }

 private:
  bool keep_;
  std::string path_;
};

std::string number_text(double v) {
  std::ostringstream s;
  s.precision(17);
  s << v;
  return s.str();
}

}  // namespace

nlohmann::json run_scale_bench(const ScaleBenchOptions& o) {
  const auto field = parse_field(o.field);
  if (!field) throw Error("bench scale: unknown field '" + o.field + "': expected sphere, torus, marschner-lobb or noise", 2);
  if (o.dims[0] < 2 || o.dims[1] < 2 || o.dims[2] < 2) throw Error("bench scale: --dims needs at least 2 voxels per axis", 2);
  if (o.budget < (16ull << 20)) throw Error("bench scale: --budget below 16 MiB leaves no room for a process", 2);
  if (o.size == 0 || o.views == 0) throw Error("bench scale: --size and --views must be positive", 2);
  if (!(o.tree_budget_fraction > 0 && o.tree_budget_fraction <= 1)) throw Error("bench scale: tree budget fraction must be in (0, 1]", 2);
  const std::vector<double> isovalues = o.isovalues.empty() ? default_isovalues(*field) : o.isovalues;
  for (double q : isovalues)
    if (!(q >= 0 && q <= 255)) throw Error("bench scale: isovalue " + number_text(q) + " is outside the u8 range 0..255", 2);
  if (o.encoding != "raw" && o.encoding != "zstd")
    throw Error("bench scale: unknown --encoding '" + o.encoding + "': expected raw or zstd", 2);
  TreeVariant variant;
  if (!parse_tree_variant(o.tree, variant))
    throw Error("bench scale: unknown tree '" + o.tree + "': expected normal, grouped, ordered or compact", 2);
  const std::string exe = o.executable.empty() ? self_executable() : o.executable;
  const uint64_t tree_budget = uint64_t(double(o.budget) * o.tree_budget_fraction);

  std::string why;
  const bool cap_available = memory_cap_available(&why);
  if (!cap_available) std::fprintf(stderr, "bench scale: no memory cgroup can be made (%s): running UNCAPPED\n", why.c_str());

  ScratchRoot root(o.keep_directory);
  const std::string dir = root.path();
  const std::string volume = dir + "/scale.vol", tree = dir + "/scale.tree";
  Runner runner(exe, dir);
  const std::string dims_text[3] = {std::to_string(o.dims[0]), std::to_string(o.dims[1]), std::to_string(o.dims[2])};
  const uint64_t voxels = o.dims[0] * o.dims[1] * o.dims[2];
  const uint64_t cells = (o.dims[0] - 1) * (o.dims[1] - 1) * (o.dims[2] - 1);
  std::vector<std::string> thread_args;
  if (o.threads > 0) thread_args = {"--threads", std::to_string(o.threads)};

  nlohmann::json steps = nlohmann::json::array();
  Table table({"step", "capped", "ok", "wall s", "throughput", "peak MiB", "cap MiB", "OOM", "read MB", "disk read MB",
               "written MB", "files MB"});
  bool all_fit = true, pipeline_ok = true;

  // Runs a step under the cap; if it fails there, runs it again without a limit (still in a
  // cgroup, to measure what it needed) so the later steps still get their inputs.
  auto run_step = [&](const Step& step, const std::function<std::pair<double, std::string>(const StepOutcome&)>& rate,
                      const std::string& label) -> std::pair<StepOutcome, StepOutcome> {
    StepOutcome capped = runner.run(step, o.budget, label);
    nlohmann::json row = {{"step", label}, {"command", step.args}, {"cap", capped.run.to_json()},
                          {"fits_cap", capped.run.succeeded() && capped.run.capped}};
    StepOutcome used = capped;
    if (!capped.run.succeeded()) {
      all_fit = false;
      row["error"] = last_line(capped.stderr_text);
      if (capped.run.capped) {
        StepOutcome free = runner.run(step, 0, label + "-uncapped");
        row["uncapped"] = free.run.to_json();
        if (!free.run.succeeded()) row["uncapped_error"] = last_line(free.stderr_text);
        used = free;
      }
    } else if (!capped.run.capped) {
      all_fit = false;
    }
    const MemoryCapResult& r = capped.run;
    uint64_t files = 0;
    nlohmann::json file_list = nlohmann::json::object();
    for (const std::string& f : step.outputs) {
      file_list[fs::path(f).filename().string()] = {{"bytes", file_bytes(f)}, {"disk_bytes", disk_bytes(f)}};
      files += disk_bytes(f);
    }
    row["files"] = file_list;
    row["disk_bytes"] = files;
    std::string throughput = "-";
    if (used.run.succeeded()) {
      const auto [value, text] = rate(used);
      row["throughput"] = value;
      row["throughput_unit"] = text.substr(text.find(' ') + 1);
      throughput = text;
    }
    if (!used.child.is_null()) row["report"] = used.child;
    steps.push_back(row);
    std::string ok = r.succeeded() ? "yes" : (r.oom_killed ? "OOM" : "exit " + std::to_string(r.exited ? r.exit_code : 128 + r.signal));
    if (!r.succeeded() && used.run.succeeded()) ok += " (uncapped: ok, peak " + mib(used.run.peak_bytes) + " MiB)";
    table.add({label, r.capped ? "yes" : "NO", ok, format_number(r.seconds, 2), throughput, mib(r.peak_bytes),
               r.capped ? mib(o.budget) : "-", r.oom_killed ? "yes" : "no", mb(r.rchar), mb(r.read_bytes), mb(r.wchar),
               mb(files)});
    return {capped, used};
  };

  const double volume_mb = double(voxels) / 1e6;  // u8: one byte a voxel
  // 1. generate
  const Step generate{"generate",
                      [&] {
                        std::vector<std::string> a{"generate", o.field, "--dims", dims_text[0], dims_text[1], dims_text[2],
                                                   "--type", "u8", "--seed", std::to_string(o.seed), "--encoding", o.encoding,
                                                   "-o", volume};
                        a.insert(a.end(), thread_args.begin(), thread_args.end());
                        return a;
                      }(),
                      {},
                      {volume},
                      false};
  [[maybe_unused]] const auto [g_capped, g] = run_step(
      generate, [&](const StepOutcome& s) { return std::pair{volume_mb / s.run.seconds, format_number(volume_mb / s.run.seconds, 1) + " MB/s"}; },
      "generate");
  pipeline_ok = g.run.succeeded();

  // 2. preprocess
  if (pipeline_ok) {
    std::vector<std::string> a{"preprocess", volume, "-o", tree, "--tree", o.tree, "--memory", std::to_string(tree_budget), "--json"};
    a.insert(a.end(), thread_args.begin(), thread_args.end());
    [[maybe_unused]] const auto [p_capped, p] = run_step(
        Step{"preprocess", a, {volume}, {tree}, true},
        [&](const StepOutcome& s) {
          const double secs = s.child.is_object() ? s.child.value("seconds", s.run.seconds) : s.run.seconds;
          return std::pair{volume_mb / secs, format_number(volume_mb / secs, 1) + " MB/s"};
        },
        "preprocess");
    pipeline_ok = p.run.succeeded();
  }

  // 3. query
  if (pipeline_ok) {
    std::vector<std::string> a{"query", tree, "--volume", volume, "--json"};
    for (double q : isovalues) a.insert(a.end(), {"--isovalue", number_text(q)});
    run_step(
        Step{"query", a, {volume, tree}, {}, true},
        [&](const StepOutcome& s) {
          const double secs = s.child.is_object() ? s.child.value("total_seconds", s.run.seconds) : s.run.seconds;
          const double rate = double(cells) * double(isovalues.size()) / std::max(secs, 1e-9) / 1e6;
          return std::pair{rate, format_number(rate, 1) + " Mcells/s"};
        },
        "query");
  }

  // 4. render each isovalue under the cap, then without one, and compare.
  nlohmann::json images = nlohmann::json::array();
  bool identical = pipeline_ok;
  if (pipeline_ok) {
    for (size_t i = 0; i < isovalues.size(); ++i) {
      const std::string q = number_text(isovalues[i]);
      auto render_step = [&](const std::string& suffix) {
        const std::string png = dir + "/render-" + std::to_string(i) + suffix + ".png";
        const std::string pfm = dir + "/render-" + std::to_string(i) + suffix + ".pfm";
        std::vector<std::string> a{"render", volume, "--tree", tree, "--iso", q, "--size", std::to_string(o.size),
                                   "--orbit", std::to_string(o.views), "--json", "-o", png, "--depth", pfm, "--lod", "off"};
        a.insert(a.end(), thread_args.begin(), thread_args.end());
        return Step{"render", a, {volume, tree}, {png, pfm}, true};
      };
      auto frame_rate = [&](const StepOutcome& s) {
        const double spf = s.child.is_object() ? s.child.value("seconds_per_frame", 0.0) : 0.0;
        return std::pair{1000 * spf, format_number(1000 * spf, 1) + " ms/frame"};
      };
      const Step capped_step = render_step("");
      [[maybe_unused]] const auto [capped, capped_or_rerun] = run_step(capped_step, frame_rate, "render q=" + q);
      // The reference image: the same command with no limit at all.
      const Step free_step = render_step("-uncapped");
      StepOutcome free = runner.run(free_step, 0, "render-" + std::to_string(i) + "-uncapped");
      nlohmann::json img = {{"isovalue", isovalues[i]}, {"uncapped_render", free.run.to_json()}};
      if (free.child.is_object()) {
        img["uncapped_seconds_per_frame"] = free.child.value("seconds_per_frame", 0.0);
        img["active_cells"] = free.child.value("active_cells", uint64_t(0));
        img["layer_bytes"] = free.child.value("layer_bytes", uint64_t(0));
      }
      const std::string& png_a = capped_step.outputs[0], &png_b = free_step.outputs[0];
      const std::string& pfm_a = capped_step.outputs[1], &pfm_b = free_step.outputs[1];
      const bool both = fs::exists(png_a) && fs::exists(png_b);
      const bool png_same = both && slurp(png_a) == slurp(png_b);
      const bool depth_same = fs::exists(pfm_a) && fs::exists(pfm_b) && slurp(pfm_a) == slurp(pfm_b);
      img["png_identical"] = png_same;
      img["depth_identical"] = depth_same;
      img["differing_pixels"] = both ? differing_pixels(png_a, png_b) : -1;
      img["capped_png"] = png_a;
      img["uncapped_png"] = png_b;
      // A render that failed under the cap was rerun uncapped over the same files: nothing to compare.
      img["capped_render_succeeded"] = capped.run.succeeded();
      identical = identical && png_same && depth_same && capped.run.succeeded();
      images.push_back(img);
      table.add({"render q=" + q + " (no cap)", "-", free.run.succeeded() ? "yes" : "failed", format_number(free.run.seconds, 2),
                 free.run.succeeded() ? frame_rate(free).second : "-", mib(free.run.peak_bytes), "-", "-", mb(free.run.rchar),
                 mb(free.run.read_bytes), mb(free.run.wchar), "-"});
    }
  }

  // 5. levels of detail: the pyramid under the same cap, then each isovalue at the level --lod auto picks.
  nlohmann::json lod = nullptr;
  if (pipeline_ok && o.levels > 0) {
    std::vector<std::string> a{"pyramid", volume, "--levels", std::to_string(o.levels), "--tree", o.tree,
                               "--memory", std::to_string(tree_budget), "--json"};
    a.insert(a.end(), thread_args.begin(), thread_args.end());
    std::vector<std::string> outputs{dir + "/scale.levels"};
    for (uint32_t k = 1; k <= o.levels; ++k)
      for (const char* ext : {".vol", ".tree"}) outputs.push_back(dir + "/scale.L" + std::to_string(k) + ext);
    const auto [pyramid_capped, pyramid] = run_step(
        Step{"pyramid", a, {volume}, outputs, true},
        [&](const StepOutcome& s) {
          const double secs = s.child.is_object() ? s.child.value("seconds", s.run.seconds) : s.run.seconds;
          return std::pair{volume_mb / secs, format_number(volume_mb / secs, 1) + " MB/s"};
        },
        "pyramid");
    lod = {{"levels", o.levels}, {"pyramid_fits_cap", pyramid_capped.run.succeeded() && pyramid_capped.run.capped}};
    if (pyramid.child.is_object()) {
      lod["pyramid"] = pyramid.child;
      for (const auto& row : steps)
        if (row["step"] == "preprocess" && row.contains("report"))
          lod["pyramid_seconds_over_preprocess_seconds"] =
              pyramid.child.value("seconds", 0.0) / std::max(1e-9, row["report"].value("seconds", 0.0));
      lod["pyramid_bytes_over_volume_bytes"] = pyramid.child.value("pyramid_bytes_ratio", 0.0);
    }
    nlohmann::json renders = nlohmann::json::array();
    for (size_t i = 0; pyramid.run.succeeded() && i < isovalues.size(); ++i) {
      const std::string q = number_text(isovalues[i]);
      const std::string png = dir + "/render-" + std::to_string(i) + "-lod.png";
      std::vector<std::string> r{"render", volume, "--tree", tree, "--iso", q, "--size", std::to_string(o.size),
                                 "--orbit", std::to_string(o.views), "--json", "-o", png, "--lod", "auto"};
      r.insert(r.end(), thread_args.begin(), thread_args.end());
      const auto [rc, ru] = run_step(
          Step{"render", r, [&] {
                 std::vector<std::string> in{volume, tree};
                 in.insert(in.end(), outputs.begin(), outputs.end());
                 return in;
               }(), {png}, true},
          [&](const StepOutcome& s) {
            const double spf = s.child.is_object() ? s.child.value("seconds_per_frame", 0.0) : 0.0;
            return std::pair{1000 * spf, format_number(1000 * spf, 1) + " ms/frame"};
          },
          "render lod q=" + q);
      nlohmann::json entry = {{"isovalue", isovalues[i]}, {"fits_cap", rc.run.succeeded() && rc.run.capped}};
      if (ru.child.is_object()) {
        entry["seconds_per_frame"] = ru.child.value("seconds_per_frame", 0.0);
        entry["level"] = ru.child["frames"][0].value("level", 0);
        entry["active_cells"] = ru.child.value("active_cells", uint64_t(0));
        entry["query_seconds"] = ru.child.value("query_seconds", 0.0);
        entry["layer_seconds"] = ru.child.value("layer_seconds", 0.0);
        if (i < images.size() && images[i].contains("uncapped_seconds_per_frame"))
          entry["speedup_over_level0"] =
              images[i]["uncapped_seconds_per_frame"].get<double>() / std::max(1e-9, entry["seconds_per_frame"].get<double>());
      }
      renders.push_back(entry);
    }
    lod["renders"] = renders;
  }

  uint64_t total_disk = 0;
  std::error_code ec;
  for (const auto& e : fs::directory_iterator(dir, ec))
    if (e.is_regular_file()) total_disk += disk_bytes(e.path().string());

  nlohmann::json report = {{"benchmark", "scale"},
                           {"machine", machine_facts()},
                           {"dims", {o.dims[0], o.dims[1], o.dims[2]}},
                           {"field", o.field},
                           {"seed", o.seed},
                           {"voxel_type", "u8"},
                           {"volume_bytes", voxels},
                           {"cells", cells},
                           {"budget", o.budget},
                           {"tree_memory_budget", tree_budget},
                           {"tree", o.tree},
                           {"encoding", o.encoding},
                           {"isovalues", isovalues},
                           {"size", o.size},
                           {"views", o.views},
                           {"capped", cap_available},
                           {"steps", steps},
                           {"images", images},
                           {"images_identical", identical},
                           {"lod", lod},
                           {"all_steps_fit", all_fit && pipeline_ok && cap_available},
                           {"directory", dir},
                           {"kept", root.kept()},
                           {"disk_bytes", total_disk}};
  if (!cap_available) report["why_uncapped"] = why;
  if (o.print_table) {
    std::printf("bench scale: %llux%llux%llu u8 %s (%s MB, %s bricks), cap %s MiB per step%s, %s tree, preprocess --memory %s MiB\n%s",
                (unsigned long long)o.dims[0], (unsigned long long)o.dims[1], (unsigned long long)o.dims[2], o.field.c_str(),
                mb(voxels).c_str(), o.encoding.c_str(), mib(o.budget).c_str(), cap_available ? "" : " (NOT ENFORCED: no cgroup)",
                o.tree.c_str(), mib(tree_budget).c_str(), table.str().c_str());
    for (const auto& img : images)
      std::printf("isovalue %s: png %s, depth %s vs the uncapped render\n", number_text(img["isovalue"].get<double>()).c_str(),
                  img["png_identical"].get<bool>() ? "identical" : "DIFFERENT",
                  img["depth_identical"].get<bool>() ? "identical" : "DIFFERENT");
    std::printf("images_identical: %s, all steps fit the cap: %s, files %s MB in %s%s\n", identical ? "true" : "false",
                report["all_steps_fit"].get<bool>() ? "yes" : "no", mb(total_disk).c_str(), dir.c_str(),
                root.kept() ? "" : " (removed)");
    std::fflush(stdout);
  }
  return report;
}

}  // namespace matryoshka

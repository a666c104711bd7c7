// Running the flying edges + Embree peer on a volume (see mesh_peer.h).
#include "bench/mesh_peer.h"

#include <sys/wait.h>

#include <array>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <vector>

#include "core/disk_space.h"
#include "core/error.h"
#include "volume/volume.h"
#include "volume/volume_region.h"

namespace matryoshka {

namespace fs = std::filesystem;

std::string find_mesh_peer(const std::string& hint) {
  std::vector<fs::path> candidates;
  if (!hint.empty()) {
    candidates.push_back(hint);
    candidates.push_back(fs::path(hint) / "compare.sh");
  } else {
    candidates.push_back("../shared/peers/embree/compare.sh");
  }
  for (const fs::path& p : candidates) {
    std::error_code ec;
    if (fs::is_regular_file(p, ec) && p.filename() == "compare.sh") return fs::absolute(p).string();
  }
  return "";
}

std::vector<CameraSpec> mesh_peer_views(uint32_t count, uint32_t size) {
  std::vector<CameraSpec> views;
  for (uint32_t k = 0; k < count; ++k) {
    CameraSpec c;
    c.azimuth = 30 + 360.0 * k / count;
    c.elevation = 25;
    c.width = c.height = size;
    views.push_back(c);
  }
  return views;
}

std::string write_raw_for_peer(const Volume& volume, const std::string& volume_path, const std::string& directory,
                               uint64_t max_bytes) {
  const Dims& d = volume.dims();
  const bool u8 = volume.type() == VoxelType::u8;
  const uint64_t voxels = d[0] * d[1] * d[2], bytes = voxels * (u8 ? 1 : 4);
  if (bytes > max_bytes)
    throw Error("the mesh peer needs a raw copy of " + human_bytes(bytes) + "; at most " + human_bytes(max_bytes) +
                " is written for it");
  fs::create_directories(directory);
  const fs::path out = fs::path(directory) / (fs::path(volume_path).stem().string() + (u8 ? ".u8.raw" : ".f32.raw"));
  std::error_code ec;
  if (fs::exists(out, ec) && fs::file_size(out, ec) == bytes && fs::last_write_time(out, ec) > fs::last_write_time(volume_path, ec))
    return out.string();
  require_disk_space(out.string(), bytes, "the raw copy for the mesh peer");
  // A z slice at a time through read_region (x fastest, as the peer reads it).
  const uint64_t slice_voxels = d[0] * d[1];
  std::vector<uint8_t> native(slice_voxels * voxel_size(volume.type()));
  std::vector<float> f32(u8 ? 0 : slice_voxels);
  const std::string partial = out.string() + ".partial";
  {
    std::ofstream f(partial, std::ios::binary | std::ios::trunc);
    if (!f) throw Error("cannot write " + partial);
    for (uint64_t z = 0; z < d[2]; ++z) {
      read_region(volume, VoxelBox{{0, 0, z}, {d[0], d[1], z + 1}}, native.data());
      if (u8) {
        f.write(reinterpret_cast<const char*>(native.data()), std::streamsize(slice_voxels));
        continue;
      }
      dispatch_voxel_type(volume.type(), [&](auto tag) {
        const auto* v = reinterpret_cast<const decltype(tag)*>(native.data());
        for (uint64_t k = 0; k < slice_voxels; ++k) f32[k] = float(v[k]);
      });
      f.write(reinterpret_cast<const char*>(f32.data()), std::streamsize(4 * slice_voxels));
    }
    if (!f.flush()) throw Error("cannot write " + partial);
  }
  fs::rename(partial, out);
  return out.string();
}

MeshPeerResult run_mesh_peer(const std::string& script, const std::string& raw, const Volume& volume, double isovalue,
                             uint32_t size, uint32_t views) {
  MeshPeerResult r;
  const Dims& d = volume.dims();
  auto quote = [](const std::string& s) {
    std::string q = "'";
    for (char c : s) q += c == '\'' ? std::string("'\\''") : std::string(1, c);
    return q + "'";
  };
  char iso[64];
  std::snprintf(iso, sizeof iso, "%.17g", isovalue);
  const std::string command = "bash " + quote(script) + " " + quote(raw) + " " + std::to_string(d[0]) + " " +
                              std::to_string(d[1]) + " " + std::to_string(d[2]) + " " +
                              (volume.type() == VoxelType::u8 ? "uint8" : "float32") + " " + iso + " " +
                              std::to_string(size) + " " + std::to_string(views) + " 2>&1";
  FILE* pipe = popen(command.c_str(), "r");
  if (!pipe) {
    r.note = "could not start " + script;
    return r;
  }
  std::string output;
  std::array<char, 4096> buffer;
  while (size_t n = std::fread(buffer.data(), 1, buffer.size(), pipe)) output.append(buffer.data(), n);
  const int status = pclose(pipe);
  // The JSON is the last line; anything before it is the build's or the tools' chatter.
  std::string last;
  for (size_t start = 0; start < output.size();) {
    const size_t end = output.find('\n', start);
    const std::string line = output.substr(start, end == std::string::npos ? std::string::npos : end - start);
    if (!line.empty()) last = line;
    if (end == std::string::npos) break;
    start = end + 1;
  }
  if (status != 0 || last.empty() || last[0] != '{') {
    r.note = "the mesh peer did not run (" + script + " exited " + std::to_string(WIFEXITED(status) ? WEXITSTATUS(status) : -1) +
             (last.empty() ? "" : ": " + last.substr(0, 200)) + "); it needs libembree-dev, python3-vtk9 and python3-numpy";
    return r;
  }
  try {
    r.report = nlohmann::json::parse(last);
    const auto& p = r.report.at("peer");
    const auto& fe = r.report.at("fe");
    r.seconds_per_frame = p.at("seconds_per_frame").get<double>();
    r.first_frame_seconds = p.at("first_frame_s").get<double>();
    r.bvh_seconds = p.at("bvh_build_median_s").get<double>();
    r.bvh_bytes = p.value("bvh_bytes", uint64_t(0));
    r.triangles = p.value("triangles", uint64_t(0));
    r.extract_seconds = fe.at("fe_median_s").get<double>();
    r.available = true;
  } catch (const std::exception& e) {
    r.note = std::string("the mesh peer's output is not what was expected: ") + e.what();
  }
  return r;
}

}  // namespace matryoshka

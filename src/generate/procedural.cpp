// Field definitions and the streaming generator.
#include "generate/procedural.h"

#include <tbb/enumerable_thread_specific.h>
#include <tbb/parallel_for.h>

#include <algorithm>
#include <cmath>
#include <vector>

#include "core/error.h"
#include "core/progress.h"

namespace matryoshka {

std::optional<Field> parse_field(const std::string& name) {
  if (name == "sphere") return Field::sphere;
  if (name == "torus") return Field::torus;
  if (name == "marschner-lobb" || name == "marschner_lobb" || name == "ml") return Field::marschner_lobb;
  if (name == "noise") return Field::noise;
  return std::nullopt;
}

const char* field_name(Field field) {
  switch (field) {
    case Field::sphere: return "sphere";
    case Field::torus: return "torus";
    case Field::marschner_lobb: return "marschner-lobb";
    case Field::noise: return "noise";
  }
  return "?";
}

namespace {

uint64_t mix(uint64_t v) {  // splitmix64 finaliser
  v += 0x9e3779b97f4a7c15ull;
  v = (v ^ (v >> 30)) * 0xbf58476d1ce4e5b9ull;
  v = (v ^ (v >> 27)) * 0x94d049bb133111ebull;
  return v ^ (v >> 31);
}

double lattice(int64_t x, int64_t y, int64_t z, uint64_t seed) {
  const uint64_t h = mix(seed ^ mix(uint64_t(x) * 0x8da6b343ull ^ mix(uint64_t(y) * 0xd8163841ull ^ mix(uint64_t(z) * 0xcb1ab31full))));
  return double(h >> 11) * (1.0 / 9007199254740992.0);
}

double smooth(double t) { return t * t * (3 - 2 * t); }

// Value noise in [0, 1], smoothstep-interpolated between hashed lattice values.
double value_noise(double x, double y, double z, uint64_t seed) {
  const double fx = std::floor(x), fy = std::floor(y), fz = std::floor(z);
  const int64_t ix = int64_t(fx), iy = int64_t(fy), iz = int64_t(fz);
  const double tx = smooth(x - fx), ty = smooth(y - fy), tz = smooth(z - fz);
  double c[2][2][2];
  for (int k = 0; k < 2; ++k)
    for (int j = 0; j < 2; ++j)
      for (int i = 0; i < 2; ++i) c[k][j][i] = lattice(ix + i, iy + j, iz + k, seed);
  auto lerp = [](double a, double b, double t) { return a + (b - a) * t; };
  const double x00 = lerp(c[0][0][0], c[0][0][1], tx), x10 = lerp(c[0][1][0], c[0][1][1], tx);
  const double x01 = lerp(c[1][0][0], c[1][0][1], tx), x11 = lerp(c[1][1][0], c[1][1][1], tx);
  return lerp(lerp(x00, x10, ty), lerp(x01, x11, ty), tz);
}

// value_noise along a row of voxels: the lattice corners change only every 1/f voxels, so they
// are hashed once per lattice cell instead of per voxel (8 hashes of 4 splitmix rounds each, per
// octave, were almost all of the generator's time). Same operations in the same order as
// value_noise, so the same doubles.
class NoiseRow {
 public:
  NoiseRow(double y, double z, double f, uint64_t seed) : f_(f), seed_(seed) {
    const double fy = std::floor(y * f), fz = std::floor(z * f);
    iy_ = int64_t(fy);
    iz_ = int64_t(fz);
    ty_ = smooth(y * f - fy);
    tz_ = smooth(z * f - fz);
  }
  double at(double x) {
    const double fx = std::floor(x * f_);
    const int64_t ix = int64_t(fx);
    if (!valid_ || ix != ix_) {
      for (int k = 0; k < 2; ++k)
        for (int j = 0; j < 2; ++j)
          for (int i = 0; i < 2; ++i) c_[k][j][i] = lattice(ix + i, iy_ + j, iz_ + k, seed_);
      ix_ = ix;
      valid_ = true;
    }
    const double tx = smooth(x * f_ - fx);
    auto lerp = [](double a, double b, double t) { return a + (b - a) * t; };
    const double x00 = lerp(c_[0][0][0], c_[0][0][1], tx), x10 = lerp(c_[0][1][0], c_[0][1][1], tx);
    const double x01 = lerp(c_[1][0][0], c_[1][0][1], tx), x11 = lerp(c_[1][1][0], c_[1][1][1], tx);
    return lerp(lerp(x00, x10, ty_), lerp(x01, x11, ty_), tz_);
  }

 private:
  double f_;
  uint64_t seed_;
  int64_t ix_ = 0, iy_, iz_;
  bool valid_ = false;
  double ty_, tz_;
  double c_[2][2][2];
};

}  // namespace

double field_value(Field field, const Dims& dims, uint64_t seed, double x, double y, double z) {
  const double cx = 0.5 * double(dims[0] - 1), cy = 0.5 * double(dims[1] - 1), cz = 0.5 * double(dims[2] - 1);
  const double min_dim = double(std::max<uint64_t>(2, std::min({dims[0], dims[1], dims[2]})));
  switch (field) {
    case Field::sphere: {
      const double r = std::sqrt((x - cx) * (x - cx) + (y - cy) * (y - cy) + (z - cz) * (z - cz));
      return std::clamp(1.0 - r / (0.5 * min_dim), 0.0, 1.0);
    }
    case Field::torus: {
      const double major = 0.3 * min_dim;
      const double planar = std::sqrt((x - cx) * (x - cx) + (y - cy) * (y - cy)) - major;
      const double d = std::sqrt(planar * planar + (z - cz) * (z - cz));
      return std::clamp(1.0 - d / (0.25 * min_dim), 0.0, 1.0);
    }
    case Field::marschner_lobb: {
      const double u = dims[0] > 1 ? 2.0 * x / double(dims[0] - 1) - 1.0 : 0.0;
      const double v = dims[1] > 1 ? 2.0 * y / double(dims[1] - 1) - 1.0 : 0.0;
      const double w = dims[2] > 1 ? 2.0 * z / double(dims[2] - 1) - 1.0 : 0.0;
      constexpr double alpha = 0.25, f_m = 6.0, pi = 3.14159265358979323846;
      const double r = std::sqrt(u * u + v * v);
      const double rho_r = std::cos(2.0 * pi * f_m * std::cos(pi * r / 2.0));
      return (1.0 - std::sin(pi * w / 2.0) + alpha * (1.0 + rho_r)) / (2.0 * (1.0 + alpha));
    }
    case Field::noise: {
      // Ridged octaves: 1 - |2n - 1| peaks on the n = 0.5 level set of each octave; sharpening
      // the ridges turns those level sets into thin sheets and, where two octaves' ridges meet,
      // tubes, like the branches of the bonsai. A radial envelope bounds the "crown".
      const double base = 3.0 / min_dim;  // three lattice cells across the volume at octave 0
      double sum = 0, weight = 1.0, total = 0;
      for (int octave = 0; octave < 4; ++octave) {
        const double f = base * double(1 << octave);
        const double n = value_noise(x * f, y * f, z * f, seed + uint64_t(octave) * 1013);
        const double ridge = 1.0 - std::fabs(2.0 * n - 1.0);
        sum += weight * ridge * ridge * ridge * ridge;
        total += weight;
        weight *= 0.5;
      }
      const double r = std::sqrt((x - cx) * (x - cx) + (y - cy) * (y - cy) + (z - cz) * (z - cz)) / (0.5 * min_dim);
      const double envelope = std::clamp(1.25 - r, 0.0, 1.0);
      return std::clamp(sum / total * envelope * 1.2, 0.0, 1.0);
    }
  }
  return 0;
}

void field_row(Field field, const Dims& dims, uint64_t seed, uint64_t y, uint64_t z, double* out) {
  if (field != Field::noise) {
    for (uint64_t x = 0; x < dims[0]; ++x) out[x] = field_value(field, dims, seed, double(x), double(y), double(z));
    return;
  }
  // The noise case of field_value, octave by octave over the row.
  const double cx = 0.5 * double(dims[0] - 1), cy = 0.5 * double(dims[1] - 1), cz = 0.5 * double(dims[2] - 1);
  const double min_dim = double(std::max<uint64_t>(2, std::min({dims[0], dims[1], dims[2]})));
  const double base = 3.0 / min_dim;
  const double yd = double(y), zd = double(z);
  NoiseRow rows[4] = {{yd, zd, base * 1, seed}, {yd, zd, base * 2, seed + 1013}, {yd, zd, base * 4, seed + 2026},
                      {yd, zd, base * 8, seed + 3039}};
  for (uint64_t x = 0; x < dims[0]; ++x) {
    const double xd = double(x);
    double sum = 0, weight = 1.0, total = 0;
    for (int octave = 0; octave < 4; ++octave) {
      const double n = rows[octave].at(xd);
      const double ridge = 1.0 - std::fabs(2.0 * n - 1.0);
      sum += weight * ridge * ridge * ridge * ridge;
      total += weight;
      weight *= 0.5;
    }
    const double r = std::sqrt((xd - cx) * (xd - cx) + (yd - cy) * (yd - cy) + (zd - cz) * (zd - cz)) / (0.5 * min_dim);
    const double envelope = std::clamp(1.25 - r, 0.0, 1.0);
    out[x] = std::clamp(sum / total * envelope * 1.2, 0.0, 1.0);
  }
}

double field_to_stored(VoxelType type, double unit_value) {
  switch (type) {
    case VoxelType::u8: return std::round(unit_value * 255.0);
    case VoxelType::u16: return std::round(unit_value * 65535.0);
    case VoxelType::i16: return std::round(unit_value * 32767.0);
    case VoxelType::f32: return double(float(unit_value));
    case VoxelType::f64: return unit_value;
  }
  return unit_value;
}

void generate_volume(const std::string& output, const GenerateOptions& options) {
  VolumeDescription d;
  d.dims = options.dims;
  d.type = options.type;
  d.spacing = options.spacing;
  d.brick_edge = options.brick_edge;
  d.encoding = options.encoding;
  d.zstd_level = options.zstd_level;
  validate_description(d, output);
  VolumeWriter writer(output, d);
  const uint64_t slice_voxels = d.dims[0] * d.dims[1];
  const uint32_t vs = voxel_size(d.type);
  // A batch of slices bounded to ~64 MiB keeps both cores busy and memory flat.
  const uint64_t batch = std::clamp<uint64_t>((64ull << 20) / std::max<uint64_t>(1, slice_voxels * vs), 1, 64);
  std::vector<uint8_t> buffer(batch * slice_voxels * vs);
  Progress progress("generate " + output, d.dims[2]);
  for (uint64_t z0 = 0; z0 < d.dims[2]; z0 += batch) {
    const uint64_t count = std::min(batch, d.dims[2] - z0);
    tbb::enumerable_thread_specific<std::vector<double>> rows;
    tbb::parallel_for(uint64_t(0), count * d.dims[1], [&](uint64_t row) {
      const uint64_t z = z0 + row / d.dims[1], y = row % d.dims[1];
      std::vector<double>& values = rows.local();
      values.resize(d.dims[0]);
      field_row(options.field, d.dims, options.seed, y, z, values.data());
      dispatch_voxel_type(d.type, [&](auto tag) {
        using T = decltype(tag);
        T* out = reinterpret_cast<T*>(buffer.data()) + row * d.dims[0];
        for (uint64_t x = 0; x < d.dims[0]; ++x) out[x] = static_cast<T>(field_to_stored(d.type, values[x]));
      });
    });
    writer.write_slices(buffer.data(), count);
    progress.advance(count);
  }
  writer.finish();
}

}  // namespace matryoshka

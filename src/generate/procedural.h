// Procedural volumes for tests, benchmarks and the demo: analytic fields sampled slice by slice,
// deterministic for a given seed, streamed to a volume file without holding the volume.
#pragma once
#include <cstdint>
#include <optional>
#include <string>

#include "volume/volume_writer.h"

namespace matryoshka {

enum class Field { sphere, torus, marschner_lobb, noise };
std::optional<Field> parse_field(const std::string& name);  // "sphere", "torus", "marschner-lobb", "noise"
const char* field_name(Field field);

// The field's value in [0, 1] at voxel (x, y, z) of a volume of `dims` voxels.
// sphere: 1 - r / (min_dim / 2), clamped (the 0.5 isosurface is a sphere of radius min_dim / 4).
// torus: 1 - d / (min_dim / 4) with d the distance to the circle of radius 0.3 * min_dim in z = centre.
// marschner_lobb: the Marschner-Lobb test signal (f_M = 6, alpha = 0.25) over [-1, 1]^3.
// noise: ridged multi-octave value noise, thin sheets and tubes at many isovalues.
double field_value(Field field, const Dims& dims, uint64_t seed, double x, double y, double z);

// field_value at every voxel x = 0..dims[0]-1 of row (y, z), the same doubles, into out[0..dims[0]);
// the noise field hashes its lattice once per lattice cell along the row instead of per voxel.
void field_row(Field field, const Dims& dims, uint64_t seed, uint64_t y, uint64_t z, double* out);

// Converts a field value in [0, 1] to the stored type: integers scale to the type's positive range.
double field_to_stored(VoxelType type, double unit_value);

struct GenerateOptions {
  Field field = Field::sphere;
  Dims dims{64, 64, 64};
  VoxelType type = VoxelType::u8;
  uint64_t seed = 1;
  std::array<double, 3> spacing{1, 1, 1};
  uint32_t brick_edge = kDefaultBrickEdge;
  BrickEncoding encoding = BrickEncoding::raw;
  int zstd_level = 3;
};

// Streams the field to `output`, a batch of slices at a time (parallel within the batch).
void generate_volume(const std::string& output, const GenerateOptions& options);

}  // namespace matryoshka

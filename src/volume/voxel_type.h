// The voxel types a volume file can hold, and the facts every reader needs about them.
#pragma once
#include <cstdint>
#include <optional>
#include <string>

namespace matryoshka {

enum class VoxelType : uint32_t { u8 = 1, u16 = 2, i16 = 3, f32 = 4, f64 = 5 };

uint32_t voxel_size(VoxelType type);
const char* voxel_type_name(VoxelType type);
std::optional<VoxelType> parse_voxel_type(const std::string& name);  // "u8", "uint8", "float"...
bool is_valid_voxel_type(uint32_t code);
bool is_float_type(VoxelType type);
// The smallest and largest value the type can hold.
double type_lowest(VoxelType type);
double type_highest(VoxelType type);

// Calls f(T{}) with T the C++ type for `type`; the one place that maps runtime types to templates.
template <typename F>
decltype(auto) dispatch_voxel_type(VoxelType type, F&& f) {
  switch (type) {
    case VoxelType::u8: return f(uint8_t{});
    case VoxelType::u16: return f(uint16_t{});
    case VoxelType::i16: return f(int16_t{});
    case VoxelType::f32: return f(float{});
    case VoxelType::f64: return f(double{});
  }
  return f(uint8_t{});
}

}  // namespace matryoshka

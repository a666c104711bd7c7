#include "volume/voxel_type.h"

#include <algorithm>
#include <cctype>
#include <limits>

namespace matryoshka {

uint32_t voxel_size(VoxelType type) {
  switch (type) {
    case VoxelType::u8: return 1;
    case VoxelType::u16: return 2;
    case VoxelType::i16: return 2;
    case VoxelType::f32: return 4;
    case VoxelType::f64: return 8;
  }
  return 0;
}

const char* voxel_type_name(VoxelType type) {
  switch (type) {
    case VoxelType::u8: return "u8";
    case VoxelType::u16: return "u16";
    case VoxelType::i16: return "i16";
    case VoxelType::f32: return "f32";
    case VoxelType::f64: return "f64";
  }
  return "?";
}

std::optional<VoxelType> parse_voxel_type(const std::string& raw_name) {
  std::string name = raw_name;
  std::transform(name.begin(), name.end(), name.begin(), [](unsigned char c) { return std::tolower(c); });
  if (name == "u8" || name == "uint8" || name == "uchar" || name == "unsigned char" ||
      name == "uint8_t" || name == "uchar8")
    return VoxelType::u8;
  if (name == "u16" || name == "uint16" || name == "ushort" || name == "unsigned short" ||
      name == "uint16_t" || name == "unsigned short int")
    return VoxelType::u16;
  if (name == "i16" || name == "int16" || name == "short" || name == "signed short" ||
      name == "int16_t" || name == "short int" || name == "signed short int")
    return VoxelType::i16;
  if (name == "f32" || name == "float" || name == "float32") return VoxelType::f32;
  if (name == "f64" || name == "double" || name == "float64") return VoxelType::f64;
  return std::nullopt;
}

bool is_valid_voxel_type(uint32_t code) { return code >= 1 && code <= 5; }
bool is_float_type(VoxelType type) { return type == VoxelType::f32 || type == VoxelType::f64; }

double type_lowest(VoxelType type) {
  return dispatch_voxel_type(type, [](auto v) { return double(std::numeric_limits<decltype(v)>::lowest()); });
}
double type_highest(VoxelType type) {
  return dispatch_voxel_type(type, [](auto v) { return double(std::numeric_limits<decltype(v)>::max()); });
}

}  // namespace matryoshka

// Frames for the wire: JPEG (libturbojpeg) while the user interacts, PNG (the bytes write_png would
// write, at a faster zlib level) once the view is still.
#pragma once
#include <cstdint>
#include <vector>

#include "render/image_io.h"

namespace matryoshka {

enum class FrameFormat { jpeg, png };

// Composites over `background` like the PNG writer, then encodes. JPEG quality in [1, 100].
std::vector<uint8_t> encode_jpeg(const Image& image, const float background[4], int quality = 85);
std::vector<uint8_t> encode_frame(FrameFormat format, const Image& image, const float background[4]);

}  // namespace matryoshka

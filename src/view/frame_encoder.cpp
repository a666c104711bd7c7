// JPEG through libturbojpeg's TurboJPEG API; one compressor per call keeps it thread-safe.
#include "view/frame_encoder.h"

#include <turbojpeg.h>

#include "core/error.h"

namespace matryoshka {

std::vector<uint8_t> encode_jpeg(const Image& image, const float background[4], int quality) {
  const std::vector<uint8_t> rgba = to_rgba8(image, background);
  tjhandle handle = tjInitCompress();
  if (!handle) throw Error("libturbojpeg: cannot create a compressor");
  unsigned char* out = nullptr;
  unsigned long size = 0;
  const int status = tjCompress2(handle, rgba.data(), int(image.width), 0, int(image.height), TJPF_RGBA, &out, &size,
                                 TJSAMP_420, quality, TJFLAG_FASTDCT);
  if (status != 0) {
    const std::string why = tjGetErrorStr2(handle);
    tjFree(out);
    tjDestroy(handle);
    throw Error("libturbojpeg: " + why);
  }
  std::vector<uint8_t> bytes(out, out + size);
  tjFree(out);
  tjDestroy(handle);
  return bytes;
}

std::vector<uint8_t> encode_frame(FrameFormat format, const Image& image, const float background[4]) {
  // zlib level 1: a still 512^2 frame encodes in a few ms instead of tens; the pixels are the same.
  return format == FrameFormat::jpeg ? encode_jpeg(image, background) : encode_png(image, background, 1);
}

}  // namespace matryoshka

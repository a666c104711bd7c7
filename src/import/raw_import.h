// Headerless raw voxels (x fastest, then y, then z), the payload of NRRD and Voreen files too.
#pragma once
#include "import/byte_source.h"
#include "volume/volume_writer.h"

namespace matryoshka {

// Streams dims.z slices from `source` (input type `input_type`, byte order given) into a volume
// of description.type, one slice in memory at a time.
void import_raw_stream(ByteSource& source, VoxelType input_type, bool big_endian,
                       const std::string& output, const VolumeDescription& description);

}  // namespace matryoshka

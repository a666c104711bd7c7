// import_volume in a child process, for the readers that are not hardened against hostile files
// (libhdf5, OpenVDB): the matryoshka executable re-run as `import ... --in-process`, its progress
// read back from fd 3, its report from stdout (--json), its error from its last "matryoshka: "
// line on stderr. Used by the CLI and the Python module alike.
#include <algorithm>
#include <cstdio>
#include <memory>

#include <nlohmann/json.hpp>

#include "core/error.h"
#include "core/memory_cap.h"
#include "core/progress.h"
#include "import/import.h"

namespace matryoshka {

namespace {

std::string number(double v) {
  char text[40];
  std::snprintf(text, sizeof text, "%.17g", v);
  return text;
}

}  // namespace

IsolationLimits import_child_limits(const ImportOptions& options, double seconds) {
  IsolationLimits limits;
  limits.seconds = seconds;
  limits.data_bytes = std::max<uint64_t>(available_memory_bytes(), 2 * options.memory_budget) + (1ull << 30);
  return limits;
}

std::vector<std::string> import_arguments(const std::string& input, const std::string& output,
                                          const ImportOptions& o, int threads) {
  // "--name=value" throughout, and "--" before the input, so no value is read as a flag.
  std::vector<std::string> a = {"import", "--output=" + output};
  auto add = [&](const std::string& name, const std::string& value) { a.push_back("--" + name + "=" + value); };
  if (o.format != ImportFormat::automatic) add("format", import_format_name(o.format));
  if (o.dims) {
    a.push_back("--dims");
    for (uint64_t d : *o.dims) a.push_back(std::to_string(d));
  }
  if (o.type) add("type", voxel_type_name(*o.type));
  if (o.big_endian) add("endian", "big");
  if (o.spacing) {
    a.push_back("--spacing");
    for (double s : *o.spacing) a.push_back(number(s));
  }
  if (o.skip_bytes) add("skip", std::to_string(o.skip_bytes));
  if (!o.grid.empty()) add("grid", o.grid);
  if (o.bbox) {
    a.push_back("--bbox");
    for (int64_t b : *o.bbox) a.push_back(std::to_string(b));
  }
  if (o.range) {
    a.push_back("--range");
    for (double r : *o.range) a.push_back(number(r));
  }
  if (o.magnitude) a.push_back("--magnitude");
  if (o.force) a.push_back("--force");
  if (!o.dataset.empty()) add("dataset", o.dataset);
  if (o.order_xyz) add("order", "xyz");
  if (o.index) add("index", std::to_string(*o.index));
  add("memory", std::to_string(o.memory_budget));
  add("brick", std::to_string(o.brick_edge));
  add("encoding", o.encoding == BrickEncoding::zstd ? "zstd" : "raw");
  add("zstd-level", std::to_string(o.zstd_level));
  add("threads", std::to_string(threads));
  a.push_back("--in-process");
  a.push_back("--json");
  add("progress-fd", "3");
  a.push_back("--");
  a.push_back(input);
  return a;
}

ImportReport import_volume_in_child(const std::string& program, const std::string& input, const std::string& output,
                                    const ImportOptions& options, const IsolationLimits& limits, int threads) {
  std::vector<std::string> argv = import_arguments(input, output, options, threads);
  argv.insert(argv.begin(), program);
  const ImportFormat format = import_format_of(input, options);
  const std::string library = format == ImportFormat::vdb ? "OpenVDB" : format == ImportFormat::hdf5 ? "HDF5" : "import";

  IsolationPipes pipes;
  pipes.capture_stdout = true;
  std::string error;  // the child's last "matryoshka: " line
  pipes.stderr_line = [&](const std::string& line) {
    static const std::string prefix = "matryoshka: ";
    if (line.rfind(prefix, 0) == 0) {
      error = line.substr(prefix.size());
    } else {
      std::fprintf(stderr, "%s\n", line.c_str());  // warnings pass through
    }
  };
  // Progress lines "DONE TOTAL LABEL" drive a meter of this process, so the caller's observer
  // (the Python callback) or terminal sees the child's work; a label change starts a new meter.
  std::unique_ptr<Progress> meter;
  std::string meter_label;
  uint64_t reported = 0;
  pipes.fd3_line = [&](const std::string& line) {
    unsigned long long done = 0, total = 0;
    int label_at = 0;
    if (std::sscanf(line.c_str(), "%llu %llu %n", &done, &total, &label_at) < 2 || label_at <= 0) return;
    const std::string label = line.substr(size_t(label_at));
    if (!meter || label != meter_label) {
      if (meter) meter->finish();
      meter = std::make_unique<Progress>(label, total);
      meter_label = label;
      reported = 0;
    }
    if (done > reported) {
      meter->advance(done - reported);
      reported = done;
    }
  };
  const int code = run_isolated(argv, input, library, limits, &pipes);
  if (code != 0)
    throw Error(error.empty() ? input + ": the " + library + " import process failed (exit " + std::to_string(code) + ")"
                              : error,
                code);
  if (meter) meter->finish();
  ImportReport r;
  try {
    const nlohmann::json j = nlohmann::json::parse(pipes.stdout_text);
    r.input = j.at("input").get<std::string>();
    r.output = j.at("output").get<std::string>();
    r.format = parse_import_format(j.at("format").get<std::string>()).value_or(format);
    for (int i = 0; i < 3; ++i) r.dims[size_t(i)] = j.at("dims").at(size_t(i)).get<uint64_t>();
    const auto type = parse_voxel_type(j.at("type").get<std::string>());
    if (!type) throw Error("unknown type");
    r.type = *type;
    r.bytes_written = j.at("bytes").get<uint64_t>();
    r.seconds = j.at("seconds").get<double>();
  } catch (const std::exception& e) {
    throw Error(input + ": the " + library + " import process finished but its report is unreadable (" + e.what() +
                "): " + program + " is perhaps not a matryoshka executable of this version");
  }
  return r;
}

}  // namespace matryoshka

// print_json and write_json_file (commands.h): the one way commands emit --json, shared by the
// matryoshka CLI, matryoshka-mpi and the fuzzed command set (named *_commands.cpp for its glob).
#include <cstdio>

#include "commands.h"
#include "core/output_file.h"

namespace matryoshka {

void print_json(const nlohmann::json& value) { std::printf("%s\n", value.dump(2).c_str()); }

void write_json_file(const std::string& path, const nlohmann::json& value) {
  OutputFile out(path);
  const std::string text = value.dump(2) + "\n";
  out.append(text.data(), text.size());
  out.commit();
}

}  // namespace matryoshka

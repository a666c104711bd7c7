// Shared pieces of the benchmark drivers: medians, table printing, machine facts.
#pragma once
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

namespace matryoshka {

double median_of(std::vector<double> values);

// A plain-text table: a header row and rows of cells, columns padded to fit.
class Table {
 public:
  explicit Table(std::vector<std::string> header) : header_(std::move(header)) {}
  void add(std::vector<std::string> row) { rows_.push_back(std::move(row)); }
  std::string str() const;

 private:
  std::vector<std::string> header_;
  std::vector<std::vector<std::string>> rows_;
};

std::string format_number(double value, int precision = 3);
nlohmann::json machine_facts();  // cores, CPU model, date

// Opens FILE as a volume, importing it into `scratch` first when it is another format.
std::string ensure_volume_file(const std::string& path, const std::string& scratch_directory);

}  // namespace matryoshka

#pragma once
// Readers for the measured datasets in data/real (whitespace-
// separated numbers, one sample per line, no header), shared by the tests
// that identify and diagnose them.

#include <Eigen/Dense>
#include <fstream>
#include <sstream>
#include <stdexcept>
#include <string>
#include <vector>

namespace loopid::testing {

/// Whitespace-separated numbers, one sample per line, no header.
inline Eigen::MatrixXd read_columns(const std::string& path) {
  std::ifstream in(path);
  if (!in) throw std::runtime_error("cannot open " + path);
  std::vector<std::vector<double>> rows;
  std::string line;
  while (std::getline(in, line)) {
    std::istringstream ls(line);
    std::vector<double> row;
    double v;
    while (ls >> v) row.push_back(v);
    if (row.empty()) continue;
    if (!rows.empty() && row.size() != rows.front().size())
      throw std::runtime_error(path + ": ragged row " + std::to_string(rows.size() + 1));
    rows.push_back(row);
  }
  if (rows.empty()) throw std::runtime_error(path + ": no data");
  Eigen::MatrixXd m(rows.size(), rows.front().size());
  for (size_t i = 0; i < rows.size(); ++i)
    for (size_t j = 0; j < rows[i].size(); ++j) m(static_cast<Eigen::Index>(i), static_cast<Eigen::Index>(j)) = rows[i][j];
  return m;
}

/// Path of a file under data/real of the repository.
inline std::string real_path(const std::string& rel) { return std::string(LOOPID_DATA_DIR) + "/real/" + rel; }

}  // namespace loopid::testing

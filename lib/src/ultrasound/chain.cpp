#include "mcscan/ultrasound/chain.h"

#include <Eigen/LU>
#include <cctype>
#include <set>

#include "mcscan/core/error.h"

namespace mcscan::ultrasound {

std::optional<std::pair<std::string, std::string>> split_transform_name(const std::string& name) {
  for (std::size_t i = 1; i + 2 < name.size(); ++i)
    if (name.compare(i, 2, "To") == 0 && std::isupper(static_cast<unsigned char>(name[i + 2])))
      return std::make_pair(name.substr(0, i), name.substr(i + 2));
  return std::nullopt;
}

std::optional<Eigen::Matrix4d> find_transform(const SequenceFrame& frame, const std::string& from, const std::string& to,
                                              const std::vector<NamedTransform>& fixed) {
  std::vector<NamedTransform> edges = fixed;
  for (const auto& [name, t] : frame.transforms) {
    if (!t.valid) continue;
    if (auto ft = split_transform_name(name)) edges.push_back({ft->first, ft->second, t.matrix});
  }
  // Depth-first; `m` maps `from` to the node.
  std::set<std::string> seen{from};
  std::vector<std::pair<std::string, Eigen::Matrix4d>> stack{{from, Eigen::Matrix4d::Identity()}};
  while (!stack.empty()) {
    const auto [node, m] = stack.back();
    stack.pop_back();
    if (node == to) return m;
    for (const auto& e : edges) {
      if (e.from == node && !seen.count(e.to)) seen.insert(e.to), stack.emplace_back(e.to, e.matrix * m);
      if (e.to == node && !seen.count(e.from)) seen.insert(e.from), stack.emplace_back(e.from, e.matrix.inverse() * m);
    }
  }
  return std::nullopt;
}

void add_slicer_chain(SequenceFrame& frame, const Eigen::Matrix4d& image_to_probe, const Eigen::Matrix4d& probe_to_reference,
                      bool pose_valid) {
  if (!image_to_probe.allFinite() || !probe_to_reference.allFinite())
    throw InvalidArgument("slicer chain", "non-finite transform");
  frame.transforms["ImageToProbe"] = {image_to_probe, true};
  frame.transforms["ProbeToReference"] = {probe_to_reference, pose_valid};
  frame.transforms["ImageToReference"] = {probe_to_reference * image_to_probe, pose_valid};
}

}  // namespace mcscan::ultrasound

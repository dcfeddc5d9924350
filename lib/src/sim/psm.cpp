#include "mcscan/sim/psm.h"

#include <nlohmann/json.hpp>

#include <algorithm>
#include <cmath>
#include <fstream>
#include <sstream>

#include "mcscan/core/error.h"
#include "mcscan/core/file.h"

namespace mcscan::sim {

namespace {

using geometry::Isometry3d;

Isometry3d link_transform(const DhJoint& j, double q) {
  double theta = j.theta_rad, d = j.d_mm;
  if (j.type == JointType::Revolute) theta += q + j.offset;
  else d += q + j.offset;
  // Modified DH (Craig): RotX(alpha) TransX(a) RotZ(theta) TransZ(d).
  const double ca = std::cos(j.alpha_rad), sa = std::sin(j.alpha_rad);
  const double ct = std::cos(theta), st = std::sin(theta);
  Isometry3d t = Isometry3d::Identity();
  t.linear() << ct, -st, 0.0, st * ca, ct * ca, -sa, st * sa, ct * sa, ca;
  t.translation() << j.a_mm, -sa * d, ca * d;
  return t;
}

void check_q(const PsmKinematics& k, const Eigen::VectorXd& q) {
  if (q.size() != k.dof())
    throw InvalidArgument("q", "has " + std::to_string(q.size()) + " values, the chain has " + std::to_string(k.dof()) + " joints");
  if (!q.allFinite()) throw InvalidArgument("q", "must be finite");
}

// Rotation error as a rotation vector (base frame) taking `r` to `r_goal`.
Eigen::Vector3d rotation_error(const Eigen::Matrix3d& r_goal, const Eigen::Matrix3d& r) {
  const Eigen::AngleAxisd aa(r_goal * r.transpose());
  return aa.angle() * aa.axis();
}

nlohmann::json parse_json_file(const std::string& path) {
  const std::string text = read_file(path, "the kinematics file");
  std::string stripped;
  try {
    stripped = strip_json_comments(text);
  } catch (const InvalidArgument& e) {  // e.g. an unterminated /* comment: name the file
    throw FileError(path, std::string("JSON parse error: ") + e.what());
  }
  try {
    return nlohmann::json::parse(stripped);
  } catch (const nlohmann::json::exception& e) {
    throw FileError(path, std::string("JSON parse error: ") + e.what());
  }
}

double number(const nlohmann::json& j, const char* key, const std::string& path, const std::string& where) {
  if (!j.contains(key)) throw FileError(path, where + "." + key + ": missing");
  if (!j[key].is_number()) throw FileError(path, where + "." + key + ": not a number");
  const double v = j[key].get<double>();
  if (!std::isfinite(v)) throw FileError(path, where + "." + key + ": not finite");
  return v;
}

void append_dh(const nlohmann::json& root, const std::string& path, std::vector<DhJoint>& out) {
  if (!root.contains("DH") || !root["DH"].is_object()) throw FileError(path, "DH: missing");
  const auto& dh = root["DH"];
  const std::string conv = dh.value("convention", std::string("modified"));
  if (conv != "modified") throw FileError(path, "DH.convention: only 'modified' is supported (got '" + conv + "')");
  if (!dh.contains("joints") || !dh["joints"].is_array() || dh["joints"].empty())
    throw FileError(path, "DH.joints: missing or empty");
  int i = 0;
  for (const auto& jj : dh["joints"]) {
    const std::string where = "DH.joints[" + std::to_string(i++) + "]";
    DhJoint j;
    j.name = jj.value("name", where);
    const std::string type = jj.value("type", std::string());
    if (type == "revolute") j.type = JointType::Revolute;
    else if (type == "prismatic") j.type = JointType::Prismatic;
    else throw FileError(path, where + ".type: must be revolute or prismatic (got '" + type + "')");
    const double to_mm = 1000.0;
    const double q_unit = j.type == JointType::Prismatic ? to_mm : 1.0;
    j.alpha_rad = number(jj, "alpha", path, where);
    j.a_mm = number(jj, "A", path, where) * to_mm;
    j.theta_rad = number(jj, "theta", path, where);
    j.d_mm = number(jj, "D", path, where) * to_mm;
    j.offset = jj.contains("offset") ? number(jj, "offset", path, where) * q_unit : 0.0;
    j.qmin = number(jj, "qmin", path, where) * q_unit;
    j.qmax = number(jj, "qmax", path, where) * q_unit;
    if (j.qmin > j.qmax) throw FileError(path, where + ".qmin: greater than qmax");
    out.push_back(j);
  }
}

// Portable seeded normal numbers (splitmix64 + Box-Muller).
double uniform01(unsigned long long& s) {
  s += 0x9E3779B97F4A7C15ull;
  unsigned long long z = s;
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
  z ^= z >> 31;
  return (static_cast<double>(z >> 11) + 0.5) * (1.0 / 9007199254740992.0);
}
double normal01(unsigned long long& s) {
  const double u1 = uniform01(s), u2 = uniform01(s);
  return std::sqrt(-2.0 * std::log(u1)) * std::cos(2.0 * M_PI * u2);
}

}  // namespace

// ---------------------------------------------------------------------------------------------
std::string strip_json_comments(const std::string& text) {
  std::string out;
  out.reserve(text.size());
  bool in_string = false;
  for (size_t i = 0; i < text.size(); ++i) {
    const char c = text[i];
    if (in_string) {
      out += c;
      if (c == '\\' && i + 1 < text.size()) out += text[++i];
      else if (c == '"') in_string = false;
      continue;
    }
    if (c == '"') {
      in_string = true;
      out += c;
    } else if (c == '/' && i + 1 < text.size() && text[i + 1] == '/') {
      while (i < text.size() && text[i] != '\n') ++i;
      out += '\n';
    } else if (c == '/' && i + 1 < text.size() && text[i + 1] == '*') {
      const size_t end = text.find("*/", i + 2);
      if (end == std::string::npos) throw InvalidArgument("json", "unterminated /* comment");
      for (size_t k = i; k < end + 2; ++k)
        if (text[k] == '\n') out += '\n';  // keep line numbers for parse errors
      i = end + 1;
    } else {
      out += c;
    }
  }
  return out;
}

PsmKinematics load_psm_kinematics(const std::string& arm_json, const std::string& tool_json) {
  PsmKinematics k;
  const auto arm = parse_json_file(arm_json);
  append_dh(arm, arm_json, k.joints);
  const auto tool = parse_json_file(tool_json);
  append_dh(tool, tool_json, k.joints);
  if (tool.contains("tooltip_offset")) {
    const auto& m = tool["tooltip_offset"];
    if (!m.is_array() || m.size() != 4) throw FileError(tool_json, "tooltip_offset: must be a 4x4 array");
    Eigen::Matrix4d mat;
    for (int r = 0; r < 4; ++r) {
      if (!m[r].is_array() || m[r].size() != 4) throw FileError(tool_json, "tooltip_offset: must be a 4x4 array");
      for (int c = 0; c < 4; ++c) {
        if (!m[r][c].is_number()) throw FileError(tool_json, "tooltip_offset: non-numeric entry");
        mat(r, c) = m[r][c].get<double>();
      }
    }
    mat.block<3, 1>(0, 3) *= 1000.0;  // m -> mm
    try {
      k.tooltip_offset = geometry::isometry_from_matrix(mat, "tooltip_offset");
    } catch (const InvalidArgument& e) {
      throw FileError(tool_json, e.what());
    }
  }
  k.validate();
  return k;
}

// ---------------------------------------------------------------------------------------------
void PsmKinematics::validate() const {
  if (joints.empty()) throw InvalidArgument("joints", "the chain is empty");
  for (size_t i = 0; i < joints.size(); ++i) {
    const auto& j = joints[i];
    const std::string f = "joints[" + std::to_string(i) + "]";
    for (double v : {j.alpha_rad, j.a_mm, j.theta_rad, j.d_mm, j.offset, j.qmin, j.qmax})
      if (!std::isfinite(v)) throw InvalidArgument(f, "has a non-finite parameter");
    if (j.qmin > j.qmax) throw InvalidArgument(f + ".qmin", "greater than qmax");
  }
  if (!geometry::is_finite(tooltip_offset)) throw InvalidArgument("tooltip_offset", "must be finite");
  if (!geometry::is_finite(base_from_rcm)) throw InvalidArgument("base_from_rcm", "must be finite");
}

std::vector<Isometry3d> PsmKinematics::frames(const Eigen::VectorXd& q) const {
  check_q(*this, q);
  std::vector<Isometry3d> out;
  out.reserve(joints.size() + 1);
  Isometry3d t = base_from_rcm;
  for (size_t i = 0; i < joints.size(); ++i) {
    t = t * link_transform(joints[i], q[static_cast<Eigen::Index>(i)]);
    out.push_back(t);
  }
  out.push_back(t * tooltip_offset);
  return out;
}

Isometry3d PsmKinematics::forward(const Eigen::VectorXd& q) const { return frames(q).back(); }

Eigen::MatrixXd PsmKinematics::jacobian(const Eigen::VectorXd& q) const {
  const auto f = frames(q);
  const Eigen::Vector3d p_ee = f.back().translation();
  Eigen::MatrixXd j(6, dof());
  for (int i = 0; i < dof(); ++i) {
    // Modified DH: joint i moves about / along z of frame i (after its own link transform).
    const Eigen::Vector3d z = f[static_cast<size_t>(i)].linear().col(2);
    const Eigen::Vector3d p = f[static_cast<size_t>(i)].translation();
    if (joints[static_cast<size_t>(i)].type == JointType::Revolute) {
      j.block<3, 1>(0, i) = z.cross(p_ee - p);
      j.block<3, 1>(3, i) = z;
    } else {
      j.block<3, 1>(0, i) = z;
      j.block<3, 1>(3, i).setZero();
    }
  }
  return j;
}

Eigen::VectorXd PsmKinematics::lower() const {
  Eigen::VectorXd v(dof());
  for (int i = 0; i < dof(); ++i) v[i] = joints[static_cast<size_t>(i)].qmin;
  return v;
}
Eigen::VectorXd PsmKinematics::upper() const {
  Eigen::VectorXd v(dof());
  for (int i = 0; i < dof(); ++i) v[i] = joints[static_cast<size_t>(i)].qmax;
  return v;
}
Eigen::VectorXd PsmKinematics::clamp(const Eigen::VectorXd& q) const {
  check_q(*this, q);
  return q.cwiseMax(lower()).cwiseMin(upper());
}
bool PsmKinematics::within_limits(const Eigen::VectorXd& q, double tol) const {
  if (q.size() != dof() || !q.allFinite()) return false;
  return ((q - lower()).array() >= -tol).all() && ((upper() - q).array() >= -tol).all();
}
Eigen::VectorXd PsmKinematics::mid_configuration(double insertion_fraction) const {
  Eigen::VectorXd q = 0.5 * (lower() + upper());
  for (int i = 0; i < dof(); ++i)
    if (joints[static_cast<size_t>(i)].type == JointType::Prismatic)
      q[i] = joints[static_cast<size_t>(i)].qmin + insertion_fraction * (joints[static_cast<size_t>(i)].qmax - joints[static_cast<size_t>(i)].qmin);
  return q;
}

// ---------------------------------------------------------------------------------------------
void IkOptions::validate() const {
  if (max_iterations < 1) throw InvalidArgument("max_iterations", "must be >= 1");
  if (!(position_tol_mm > 0 && std::isfinite(position_tol_mm))) throw InvalidArgument("position_tol_mm", "must be > 0");
  if (!(rotation_tol_rad > 0 && std::isfinite(rotation_tol_rad))) throw InvalidArgument("rotation_tol_rad", "must be > 0");
  if (!(rotation_weight_mm > 0 && std::isfinite(rotation_weight_mm))) throw InvalidArgument("rotation_weight_mm", "must be > 0");
  if (!(damping > 0 && std::isfinite(damping))) throw InvalidArgument("damping", "must be > 0");
  if (!(max_step_mm > 0 && std::isfinite(max_step_mm))) throw InvalidArgument("max_step_mm", "must be > 0");
  if (restarts < 0) throw InvalidArgument("restarts", "must be >= 0");
}

namespace {

IkResult dls_from(const PsmKinematics& kin, const Isometry3d& goal, const Eigen::VectorXd& seed, const IkOptions& o) {
  const int n = kin.dof();
  const Eigen::VectorXd lo = kin.lower(), hi = kin.upper();
  const double w = o.rotation_weight_mm;
  IkResult r;
  r.q = seed.cwiseMax(lo).cwiseMin(hi);
  auto weighted_error = [&](const Eigen::VectorXd& q, Isometry3d& pose) {
    pose = kin.forward(q);
    Eigen::Matrix<double, 6, 1> e;
    e.head<3>() = goal.translation() - pose.translation();
    e.tail<3>() = w * rotation_error(goal.linear(), pose.linear());
    return e;
  };
  Isometry3d pose;
  Eigen::Matrix<double, 6, 1> e = weighted_error(r.q, pose);
  double cost = e.squaredNorm();
  double lambda = o.damping;
  const Eigen::Matrix<double, 6, 6> I6 = Eigen::Matrix<double, 6, 6>::Identity();
  for (r.iterations = 0; r.iterations < o.max_iterations; ++r.iterations) {
    const double pe = e.head<3>().norm(), re = e.tail<3>().norm() / w;
    if (pe <= o.position_tol_mm && re <= o.rotation_tol_rad) break;
    Eigen::MatrixXd J = kin.jacobian(r.q);
    J.bottomRows<3>() *= w;
    Eigen::Matrix<double, 6, 1> target = e;
    const double en = target.norm();
    if (en > o.max_step_mm) target *= o.max_step_mm / en;
    // Active set: freeze joints sitting at a limit when the unconstrained step pushes them out.
    Eigen::VectorXd dq;
    std::vector<bool> frozen(static_cast<size_t>(n), false);
    for (int pass = 0; pass < 2; ++pass) {
      Eigen::MatrixXd Jf = J;
      for (int i = 0; i < n; ++i)
        if (frozen[static_cast<size_t>(i)]) Jf.col(i).setZero();
      const Eigen::Matrix<double, 6, 6> A = Jf * Jf.transpose() + lambda * lambda * I6;
      dq = Jf.transpose() * A.ldlt().solve(target);
      bool changed = false;
      for (int i = 0; i < n; ++i) {
        const bool at_lo = r.q[i] <= lo[i] + 1e-12 && dq[i] < 0;
        const bool at_hi = r.q[i] >= hi[i] - 1e-12 && dq[i] > 0;
        if ((at_lo || at_hi) && !frozen[static_cast<size_t>(i)]) frozen[static_cast<size_t>(i)] = changed = true;
      }
      if (!changed) break;
    }
    const Eigen::VectorXd q_new = (r.q + dq).cwiseMax(lo).cwiseMin(hi);
    Isometry3d pose_new;
    const Eigen::Matrix<double, 6, 1> e_new = weighted_error(q_new, pose_new);
    const double cost_new = e_new.squaredNorm();
    if (cost_new < cost) {  // accept, trust the linearisation more
      r.q = q_new;
      e = e_new;
      cost = cost_new;
      lambda = std::max(lambda * 0.3, 1e-6);
    } else {  // reject, damp more
      lambda *= 4.0;
      if (lambda > 1e6) break;
    }
  }
  r.position_error_mm = e.head<3>().norm();
  r.rotation_error_rad = e.tail<3>().norm() / w;
  r.converged = r.position_error_mm <= o.position_tol_mm && r.rotation_error_rad <= o.rotation_tol_rad;
  return r;
}

}  // namespace

IkResult inverse_kinematics(const PsmKinematics& kin, const Isometry3d& base_from_ee_goal, const Eigen::VectorXd& q_seed,
                            const IkOptions& options) {
  options.validate();
  check_q(kin, q_seed);
  if (!geometry::is_finite(base_from_ee_goal)) throw InvalidArgument("base_from_ee_goal", "must be finite");
  IkResult best = dls_from(kin, base_from_ee_goal, q_seed, options);
  const double fractions[] = {0.5, 0.25, 0.75};
  for (int k = 0; k < options.restarts && !best.converged; ++k) {
    Eigen::VectorXd seed = kin.mid_configuration(fractions[k % 3]);
    // Keep the seed's wrist roll if possible: nearest solution branch.
    IkResult r = dls_from(kin, base_from_ee_goal, seed, options);
    r.iterations += best.iterations;
    const double score_r = r.position_error_mm + options.rotation_weight_mm * r.rotation_error_rad;
    const double score_b = best.position_error_mm + options.rotation_weight_mm * best.rotation_error_rad;
    if (r.converged || score_r < score_b) best = r;
  }
  std::ostringstream msg;
  msg << (best.converged ? "converged" : "not converged") << " after " << best.iterations
      << " iterations: residual " << best.position_error_mm << " mm, " << best.rotation_error_rad << " rad";
  best.message = msg.str();
  return best;
}

// ---------------------------------------------------------------------------------------------
void SimulatedPsmOptions::validate() const {
  if (!(servo_period_s > 0 && servo_period_s <= 0.1)) throw InvalidArgument("servo_period_s", "must be in (0, 0.1] s");
  if (!(latency_s >= 0 && latency_s <= 5.0)) throw InvalidArgument("latency_s", "must be in [0, 5] s");
  if (!(bandwidth_hz > 0 && std::isfinite(bandwidth_hz))) throw InvalidArgument("bandwidth_hz", "must be > 0");
  if (2.0 * M_PI * bandwidth_hz * servo_period_s >= 1.0)
    throw InvalidArgument("bandwidth_hz", "too high for servo_period_s (2 pi f dt must be < 1)");
  for (size_t i = 0; i < max_joint_velocity.size(); ++i)
    if (!(max_joint_velocity[i] > 0 && std::isfinite(max_joint_velocity[i])))
      throw InvalidArgument("max_joint_velocity[" + std::to_string(i) + "]", "must be > 0");
  if (!(noise_translation_mm >= 0 && std::isfinite(noise_translation_mm)))
    throw InvalidArgument("noise_translation_mm", "must be >= 0");
  if (!(noise_rotation_rad >= 0 && std::isfinite(noise_rotation_rad)))
    throw InvalidArgument("noise_rotation_rad", "must be >= 0");
  if (!(accept_position_mm >= 0 && std::isfinite(accept_position_mm)))
    throw InvalidArgument("accept_position_mm", "must be >= 0");
  if (!(accept_rotation_rad >= 0 && std::isfinite(accept_rotation_rad)))
    throw InvalidArgument("accept_rotation_rad", "must be >= 0");
  ik.validate();
}

SimulatedPsm::SimulatedPsm(PsmKinematics kinematics, SimulatedPsmOptions options, const Eigen::VectorXd& q_initial)
    : kin_(std::move(kinematics)), opt_(std::move(options)), rng_state_(opt_.seed) {
  kin_.validate();
  opt_.validate();
  if (static_cast<int>(opt_.max_joint_velocity.size()) != kin_.dof())
    throw InvalidArgument("max_joint_velocity", "needs one value per joint (" + std::to_string(kin_.dof()) + ")");
  if (q_initial.size() != kin_.dof() || !kin_.within_limits(q_initial))
    throw InvalidArgument("q_initial", "must have one finite value per joint, within the joint limits");
  q_ = q_goal_ = q_active_ = q_initial;
  sample_noise();
}

ServoResult SimulatedPsm::servo_cp(const Isometry3d& base_from_ee_goal) {
  ServoResult out;
  if (!geometry::is_finite(base_from_ee_goal)) {
    out.message = "servo_cp rejected: goal is not finite";
    return out;
  }
  out.ik = inverse_kinematics(kin_, base_from_ee_goal, q_goal_, opt_.ik);
  const bool close_enough = out.ik.position_error_mm <= opt_.accept_position_mm &&
                            out.ik.rotation_error_rad <= opt_.accept_rotation_rad;
  if (!out.ik.converged && !close_enough) {
    out.message = "servo_cp rejected: IK " + out.ik.message;
    return out;
  }
  q_goal_ = out.ik.q;
  pending_.push_back({time_s_ + opt_.latency_s, q_goal_});
  out.accepted = true;
  out.message = out.ik.converged ? "accepted" : "accepted (closest reachable pose: IK " + out.ik.message + ")";
  return out;
}

void SimulatedPsm::servo_jp(const Eigen::VectorXd& q_goal) {
  check_q(kin_, q_goal);
  q_goal_ = kin_.clamp(q_goal);
  pending_.push_back({time_s_ + opt_.latency_s, q_goal_});
}

void SimulatedPsm::step(double dt_s) {
  if (!(dt_s > 0 && std::isfinite(dt_s))) throw InvalidArgument("dt_s", "must be finite and > 0");
  since_tick_s_ += dt_s;
  const double h = opt_.servo_period_s;
  while (since_tick_s_ >= h - 1e-12) {
    tick(h);
    since_tick_s_ -= h;
  }
}

void SimulatedPsm::tick(double h) {
  time_s_ += h;
  while (!pending_.empty() && pending_.front().apply_time_s <= time_s_ + 1e-12) {
    q_active_ = pending_.front().q;
    pending_.pop_front();
  }
  const double k = 2.0 * M_PI * opt_.bandwidth_hz;
  for (int i = 0; i < kin_.dof(); ++i) {
    const double vmax = opt_.max_joint_velocity[static_cast<size_t>(i)];
    const double v = std::clamp(k * (q_active_[i] - q_[i]), -vmax, vmax);
    q_[i] += v * h;
  }
  q_ = kin_.clamp(q_);
  sample_noise();
}

void SimulatedPsm::sample_noise() {
  Isometry3d noise = Isometry3d::Identity();
  if (opt_.noise_translation_mm > 0 || opt_.noise_rotation_rad > 0) {
    Eigen::Vector3d dt, dr;
    for (int i = 0; i < 3; ++i) dt[i] = opt_.noise_translation_mm * normal01(rng_state_);
    for (int i = 0; i < 3; ++i) dr[i] = opt_.noise_rotation_rad * normal01(rng_state_);
    noise = geometry::make_isometry(dr, dt);
  }
  const Isometry3d truth = kin_.forward(q_);
  measured_cp_ = truth;
  measured_cp_.linear() = noise.linear() * truth.linear();
  measured_cp_.translation() = truth.translation() + noise.translation();
}

}  // namespace mcscan::sim

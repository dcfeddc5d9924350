#pragma once
// Simulated dVRK PSM (issue 6, item 3) built from the dVRK's own kinematics files:
// PSM.json (arm: yaw, pitch, insertion) + LARGE_NEEDLE_DRIVER_400006.json (tool: roll,
// wrist_pitch, wrist_yaw, tooltip_offset). Modified DH (Craig), as cisst's robDH:
//   link_i = RotX(alpha_i) * TransX(A_i) * RotZ(theta_i) * TransZ(D_i),
//   revolute: theta_i += q_i + offset_i,  prismatic: D_i += q_i + offset_i.
// The chain's origin is the remote centre of motion (RCM):
//   measured_cp = base_from_rcm (the dVRK's base_frame) * DH(q) * tooltip_offset.
// Files are in metres; mcscan uses mm: prismatic joint values, offsets and limits are in mm,
// revolute ones in rad.
#include <Eigen/Core>
#include <deque>
#include <string>
#include <vector>

#include "mcscan/geometry/transforms.h"

namespace mcscan::sim {

enum class JointType { Revolute, Prismatic };

struct DhJoint {
  std::string name;
  JointType type = JointType::Revolute;
  double alpha_rad = 0.0;
  double a_mm = 0.0;
  double theta_rad = 0.0;
  double d_mm = 0.0;
  double offset = 0.0;  // rad (revolute) or mm (prismatic)
  double qmin = 0.0;    // rad or mm
  double qmax = 0.0;    // rad or mm
};

struct PsmKinematics {
  std::vector<DhJoint> joints;  // arm joints then tool joints (6 for the PSM + needle driver)
  geometry::Isometry3d tooltip_offset = geometry::Isometry3d::Identity();  // last link -> ee (mm)
  geometry::Isometry3d base_from_rcm = geometry::Isometry3d::Identity();   // dVRK base_frame (mm)

  /// Throws InvalidArgument naming the field (joints[i].qmin ...) on empty chains, non-finite
  /// values or qmin > qmax.
  void validate() const;
  int dof() const { return static_cast<int>(joints.size()); }

  /// base_from_ee for joint values q (rad / mm). Throws InvalidArgument("q") on a size mismatch.
  geometry::Isometry3d forward(const Eigen::VectorXd& q) const;
  /// base_from_link_i for i = 0..dof-1 (frame of joint i after its own transform), then base_from_ee.
  std::vector<geometry::Isometry3d> frames(const Eigen::VectorXd& q) const;
  /// Geometric Jacobian at the ee origin in the base frame: rows 0-2 linear (mm per unit of q),
  /// rows 3-5 angular (rad per unit of q).
  Eigen::MatrixXd jacobian(const Eigen::VectorXd& q) const;

  Eigen::VectorXd lower() const;
  Eigen::VectorXd upper() const;
  Eigen::VectorXd clamp(const Eigen::VectorXd& q) const;
  bool within_limits(const Eigen::VectorXd& q, double tol = 1e-9) const;
  /// Middle of the limits, with the insertion joint at `insertion_fraction` of its range.
  Eigen::VectorXd mid_configuration(double insertion_fraction = 0.5) const;
};

/// Removes // and /* */ comments outside JSON strings (the dVRK's files carry them).
std::string strip_json_comments(const std::string& text);

/// Reads the arm file then the tool file and concatenates their DH chains; the tool file's
/// "tooltip_offset" (4x4, metres) becomes `tooltip_offset` (mm). Throws FileError naming the
/// file and field (e.g. "DH.joints[2].qmax") when missing or malformed.
PsmKinematics load_psm_kinematics(const std::string& arm_json, const std::string& tool_json);

struct IkOptions {
  int max_iterations = 100;
  double position_tol_mm = 1e-4;       // converged when both tolerances are met
  double rotation_tol_rad = 1e-6;
  double rotation_weight_mm = 50.0;    // mm per rad: weighs orientation against position errors
  double damping = 0.5;                // initial lambda of damped least squares (weighted units)
  double max_step_mm = 20.0;           // clamp of the weighted error per iteration (trust region)
  int restarts = 2;                    // extra seeds (mid-range configurations) when stuck
  void validate() const;
};

struct IkResult {
  bool converged = false;
  std::string message;
  Eigen::VectorXd q;                 // always within the joint limits
  double position_error_mm = 0.0;    // residual at q
  double rotation_error_rad = 0.0;
  int iterations = 0;
};

/// Damped-least-squares inverse kinematics with joint limits (joints at a limit that the step
/// would push further are frozen for that step). `q_seed` is the starting configuration
/// (clamped to the limits). Unreachable goals return converged = false with the closest q.
IkResult inverse_kinematics(const PsmKinematics& kin, const geometry::Isometry3d& base_from_ee_goal,
                            const Eigen::VectorXd& q_seed, const IkOptions& options = {});

struct SimulatedPsmOptions {
  double servo_period_s = 0.001;    // internal period of the simulated controller (dVRK: 1 kHz)
  double latency_s = 0.003;         // command received -> joint setpoint applied (3 periods)
  double bandwidth_hz = 10.0;       // first-order joint tracking: dq/dt = 2 pi f (q_goal - q)
  std::vector<double> max_joint_velocity = {1.5, 1.5, 100.0, 3.0, 3.0, 3.0};  // rad/s, mm/s
  double noise_translation_mm = 0.05;  // measured_cp noise, 1 sigma per axis (0: none)
  double noise_rotation_rad = 0.0005;  // measured_cp noise, 1 sigma per axis (0: none)
  unsigned long long seed = 1;
  IkOptions ik;
  double accept_position_mm = 0.05;   // servo_cp also accepts a non-converged IK within these
  double accept_rotation_rad = 0.002;  // residuals (goal just past a joint limit); else rejected
  /// Throws InvalidArgument naming the field.
  void validate() const;
};

struct ServoResult {
  bool accepted = false;  // false: goal rejected (not finite, or IK did not converge); arm holds
  std::string message;
  IkResult ik;
};

/// A PSM following servo_cp goals with latency, first-order bandwidth and joint velocity limits.
/// Time advances only through step().
class SimulatedPsm {
 public:
  /// Validates everything; q_initial must lie within the joint limits (InvalidArgument("q_initial")).
  SimulatedPsm(PsmKinematics kinematics, SimulatedPsmOptions options, const Eigen::VectorXd& q_initial);

  /// Cartesian goal base_from_ee_goal (mm). IK is solved now (seeded by the last goal); the joint
  /// goal reaches the arm after `latency_s`.
  ServoResult servo_cp(const geometry::Isometry3d& base_from_ee_goal);
  /// Joint goal (clamped to the limits), with the same latency. Throws InvalidArgument on a bad size
  /// or non-finite values.
  void servo_jp(const Eigen::VectorXd& q_goal);
  /// Advances the simulation by dt_s (> 0) in servo periods.
  void step(double dt_s);

  double time_s() const { return time_s_; }
  /// Noisy measured pose (noise drawn once per servo period, seeded).
  geometry::Isometry3d measured_cp() const { return measured_cp_; }
  /// Noise-free pose (ground truth for evaluation).
  geometry::Isometry3d true_cp() const { return kin_.forward(q_); }
  const Eigen::VectorXd& measured_js() const { return q_; }
  /// Last accepted Cartesian goal (FK of the last joint goal).
  geometry::Isometry3d setpoint_cp() const { return kin_.forward(q_goal_); }
  const Eigen::VectorXd& setpoint_js() const { return q_goal_; }
  const PsmKinematics& kinematics() const { return kin_; }
  const SimulatedPsmOptions& options() const { return opt_; }

 private:
  struct Pending {
    double apply_time_s;
    Eigen::VectorXd q;
  };
  void tick(double h);
  void sample_noise();

  PsmKinematics kin_;
  SimulatedPsmOptions opt_;
  Eigen::VectorXd q_, q_goal_, q_active_;
  std::deque<Pending> pending_;
  double time_s_ = 0.0;
  double since_tick_s_ = 0.0;
  unsigned long long rng_state_;
  geometry::Isometry3d measured_cp_;
};

}  // namespace mcscan::sim

// The limb as Pinocchio sees it: the open tree built from the URDF and the two loop closures
// (FrameAnchor constraints), with the closure residual and its Jacobians.
//
// The Python package builds the same model from the same URDF text (limbmodel.model.limb);
// this is the copy the per-frame solvers run on. Units are SI throughout (m, rad, N, N·m).
#pragma once

#include <array>
#include <limits>
#include <memory>
#include <mutex>
#include <stdexcept>
#include <string>
#include <vector>

#include <Eigen/Core>
#include <Eigen/LU>

#include "pinocchio/algorithm/jacobian.hpp"
#include "pinocchio/algorithm/kinematics.hpp"
#include "pinocchio/algorithm/rnea.hpp"
#include "pinocchio/constraints.hpp"
#include "pinocchio/multibody.hpp"
#include "pinocchio/parsers/urdf.hpp"
#include "pinocchio/spatial.hpp"

namespace limbmodel {

using pinocchio::Data;
using pinocchio::JointIndex;
using pinocchio::Model;
using pinocchio::SE3;
using Vec = Eigen::VectorXd;
using Vec3 = Eigen::Vector3d;
using Vec6 = Eigen::Matrix<double, 6, 1>;
using Vec12 = Eigen::Matrix<double, 12, 1>;
using Mat12 = Eigen::Matrix<double, 12, 12>;
using Mat6 = Eigen::Matrix<double, 6, 6>;
using Mat4 = Eigen::Matrix4d;
using Mat12N = Eigen::Matrix<double, 12, Eigen::Dynamic>;
using Anchor = pinocchio::FrameAnchorConstraintModel;
using AnchorData = pinocchio::FrameAnchorConstraintData;

constexpr double NaN = std::numeric_limits<double>::quiet_NaN();
constexpr double Inf = std::numeric_limits<double>::infinity();
/// 2π, the double nearest it (the value of the non-standard 2 * M_PI, exactly).
constexpr double TWO_PI = 6.283185307179586476925286766559;

/// One loop cut: the joint and placement of cut frame c1, then of c2 (FrameAnchor's residual is log6(c1Mc2)).
struct Cut {
  JointIndex joint1;
  SE3 placement1;
  JointIndex joint2;
  SE3 placement2;
};

/// The largest |x_i|, or NaN if any x_i is NaN.
template <typename Derived>
double max_abs(const Eigen::MatrixBase<Derived>& x) {
  double m = 0.0;
  for (Eigen::Index i = 0; i < x.size(); ++i) {
    const double a = std::abs(x(i));
    if (std::isnan(a)) return NaN;
    if (a > m) m = a;
  }
  return m;
}

/// Partial-pivoting LU of a 12×12 matrix that knows whether it hit an exact zero pivot (LAPACK's info > 0).
struct LU12 {
  Eigen::PartialPivLU<Mat12> lu;
  bool singular = true;

  LU12() = default;
  explicit LU12(const Mat12& a) : lu(a) {
    singular = false;
    for (int i = 0; i < 12; ++i) {
      if (lu.matrixLU()(i, i) == 0.0) singular = true;
    }
  }
  Vec12 solve(const Vec12& b) const { return lu.solve(b); }
};

/// ‖a ∘ scale‖∞ ‖(a ∘ scale)⁻¹‖∞ from the LU of a (inf if singular): the unit-free condition number.
inline double scaled_cond(const Mat12& a, const LU12& lu, const Mat12& scale) {
  if (lu.singular) return Inf;
  const Mat12 inverse = lu.lu.inverse();
  const double norm_a = a.cwiseProduct(scale).cwiseAbs().rowwise().sum().maxCoeff();
  const double norm_inv = inverse.cwiseQuotient(scale.transpose()).cwiseAbs().rowwise().sum().maxCoeff();
  return norm_a * norm_inv;
}

/// An argument of the wrong shape, size or element count: Python's limbmodel.errors.ShapeError.
struct ShapeError : std::invalid_argument {
  using std::invalid_argument::invalid_argument;
};

/// Any other argument the kernel refuses (an index out of range, a bad setting): InvalidParameterError.
struct ArgumentError : std::invalid_argument {
  using std::invalid_argument::invalid_argument;
};

/// What every call on a limb shares and only reads: the open tree and its two loop cuts. Never modified
/// once built (moving a cut builds a new one), so any number of threads may read it at once.
struct LimbShared {
  Model model;
  std::vector<Anchor> anchors;
};

/// One call's Pinocchio workspace on a LimbShared: Data, the cuts' constraint data and scratch buffers.
/// The residual and its Jacobians at q; only one thread may use a workspace at a time.
class Workspace {
 public:
  explicit Workspace(std::shared_ptr<const LimbShared> shared_state)
      : shared(std::move(shared_state)), data(shared->model) {
    for (const Anchor& a : shared->anchors) anchor_data.push_back(a.createData());
    jacobian = Mat12N::Zero(12, shared->model.nv);
    twist = Mat12N::Zero(12, shared->model.nv);
    block = Eigen::Matrix<double, 6, Eigen::Dynamic>::Zero(6, shared->model.nv);
  }

  const Model& model() const { return shared->model; }
  int nq() const { return shared->model.nq; }

  /// The 12 closure residuals at q (loop 1 then loop 2; linear m, angular rad), from forward kinematics.
  const Vec12& evaluate(const Vec& q) {
    pinocchio::forwardKinematics(model(), data, q);
    place_cuts();
    return residual;
  }

  /// Only the relative-twist Jacobian (12, nq) at q: each cut's frame-2 twist relative to frame 1, in frame 1.
  const Mat12N& twist_jacobian(const Vec& q) {
    pinocchio::computeJointJacobians(model(), data, q);
    place_cuts();
    for (int k = 0; k < 2; ++k) {
      block.setZero();
      shared->anchors[k].jacobian(model(), data, anchor_data[k], block);  // reads the cut's placement oMc1
      twist.middleRows<6>(6 * k) = block;
    }
    return twist;
  }

  /// The residual and its exact Jacobian (12, nq) at q: Jlog6(c1Mc2) · Ad(c2Mc1) · J_twist per loop.
  const Mat12N& evaluate_with_jacobian(const Vec& q) {
    twist_jacobian(q);
    for (int k = 0; k < 2; ++k) {
      const SE3& c1Mc2 = anchor_data[k].c1Mc2;
      Mat6 jlog;
      pinocchio::Jlog6(c1Mc2, jlog);
      jacobian.middleRows<6>(6 * k).noalias() = jlog * (c1Mc2.inverse().toActionMatrix() * twist.middleRows<6>(6 * k));
    }
    return jacobian;
  }

  /// J q̇ and J q̈ + J̇ q̇ of both loops (12 each), after forward kinematics at (q, v, a).
  void constraint_errors(const Vec& q, const Vec& v, const Vec& a, Vec12& velocity_error, Vec12& acceleration_error) {
    pinocchio::forwardKinematics(model(), data, q, v, a);
    for (int k = 0; k < 2; ++k) {
      shared->anchors[k].calc(model(), data, anchor_data[k]);
      velocity_error.segment<6>(6 * k) = anchor_data[k].constraint_velocity_error;
      acceleration_error.segment<6>(6 * k) = anchor_data[k].constraint_acceleration_error;
    }
  }

  std::shared_ptr<const LimbShared> shared;
  Data data;
  std::vector<AnchorData> anchor_data;
  Vec12 residual = Vec12::Zero();
  Mat12N jacobian;
  Mat12N twist;

 private:
  /// Each cut's placements and position error, as FrameAnchor's calc() computes them (the tests check them to
  /// the bit), without the velocity, acceleration and A-matrix terms calc() also fills (about 0.8 µs a cut): the
  /// residual and the Jacobian need only these, and the displacement evaluates them several times a frame.
  void place_cuts() {
    for (int k = 0; k < 2; ++k) {
      const Anchor& a = shared->anchors[k];
      AnchorData& d = anchor_data[k];
      d.oMc1 = a.joint1_id > 0 ? SE3(data.oMi[a.joint1_id] * a.joint1_placement) : a.joint1_placement;
      d.oMc2 = a.joint2_id > 0 ? SE3(data.oMi[a.joint2_id] * a.joint2_placement) : a.joint2_placement;
      d.c1Mc2 = d.oMc1.actInv(d.oMc2);
      d.constraint_position_error = pinocchio::log6(d.c1Mc2).toVector();
      residual.segment<6>(6 * k) = d.constraint_position_error;
    }
  }
  Eigen::Matrix<double, 6, Eigen::Dynamic> block;
};

/// The limb: its shared state (swapped whole when a cut moves) and a pool of workspaces on it.
/// Thread-safe: each call leases a workspace of its own (WorkspaceLease), so calls on one Limb from
/// several threads do not share any Data; a cut moved during a call affects only the calls that start after.
class Limb {
 public:
  Limb(const std::string& urdf_text, const Vec3& gravity_m_s2, const std::vector<Cut>& cuts) {
    auto s = std::make_shared<LimbShared>();
    pinocchio::urdf::buildModelFromXML(urdf_text, s->model);
    s->model.gravity = pinocchio::Motion(gravity_m_s2, Vec3::Zero());
    if (cuts.size() != 2) throw ArgumentError("the limb has 2 loop cuts, got " + std::to_string(cuts.size()));
    for (const Cut& c : cuts) {
      if (c.joint1 >= static_cast<JointIndex>(s->model.njoints) ||
          c.joint2 >= static_cast<JointIndex>(s->model.njoints))
        throw ArgumentError("a loop cut names a joint the model does not have");
      s->anchors.emplace_back(s->model, c.joint1, c.placement1, c.joint2, c.placement2);
    }
    if (s->model.nq != 15 || s->model.nv != 15)
      throw ArgumentError("the limb model must have 15 coordinates, got " + std::to_string(s->model.nq));
    shared_ = std::move(s);
  }

  /// Another limb on the same (never modified) shared state, with a pool of its own.
  Limb(const Limb& other) : shared_(other.shared()) {}

  /// The current shared state: a call holds it for its whole duration.
  std::shared_ptr<const LimbShared> shared() const {
    std::lock_guard<std::mutex> lock(mutex_);
    return shared_;
  }

  int nq() const { return shared()->model.nq; }
  int nv() const { return shared()->model.nv; }
  int njoints() const { return shared()->model.njoints; }

  /// Move cut k's frame c1 (its placement in its joint's frame), e.g. the robot plane's height r1z.
  void set_cut_placement1(int k, const SE3& placement) {
    if (k < 0 || k > 1) throw ArgumentError("loop cut index must be 0 or 1, got " + std::to_string(k));
    auto s = std::make_shared<LimbShared>(*shared());
    const Anchor& a = s->anchors[k];
    s->anchors[k] = Anchor(s->model, a.joint1_id, placement, a.joint2_id, a.joint2_placement);
    std::lock_guard<std::mutex> lock(mutex_);
    shared_ = std::move(s);
    pool_.clear();
  }

  /// A workspace on the current shared state, taken from the pool (or new) and given back to it when done.
  class WorkspaceLease {
   public:
    WorkspaceLease(const Limb& limb, std::unique_ptr<Workspace> ws) : limb_(limb), ws_(std::move(ws)) {}
    WorkspaceLease(const WorkspaceLease&) = delete;
    WorkspaceLease& operator=(const WorkspaceLease&) = delete;
    ~WorkspaceLease() { limb_.give_back(std::move(ws_)); }
    Workspace& operator*() const { return *ws_; }
    Workspace* operator->() const { return ws_.get(); }

   private:
    const Limb& limb_;
    std::unique_ptr<Workspace> ws_;
  };

  WorkspaceLease lease() const {
    std::unique_ptr<Workspace> ws;
    std::shared_ptr<const LimbShared> s;
    {
      std::lock_guard<std::mutex> lock(mutex_);
      s = shared_;
      if (!pool_.empty()) {
        ws = std::move(pool_.back());
        pool_.pop_back();
      }
    }
    if (!ws) ws = std::make_unique<Workspace>(std::move(s));
    return WorkspaceLease(*this, std::move(ws));
  }

 private:
  void give_back(std::unique_ptr<Workspace> ws) const {
    std::lock_guard<std::mutex> lock(mutex_);
    if (ws->shared == shared_ && pool_.size() < MAX_POOL) pool_.push_back(std::move(ws));  // else dropped
  }

  static constexpr size_t MAX_POOL = 8;
  mutable std::mutex mutex_;
  std::shared_ptr<const LimbShared> shared_;
  mutable std::vector<std::unique_ptr<Workspace>> pool_;
};

}  // namespace limbmodel

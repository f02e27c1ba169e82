// The limb as Pinocchio sees it: the open tree built from the URDF and the two loop closures
// (FrameAnchor constraints), with the closure residual and its Jacobians.
//
// The Python package builds the same model from the same URDF text (limbmodel.model.limb);
// this is the copy the per-frame solvers run on. Units are SI throughout (m, rad, N, N·m).
#pragma once

#include <array>
#include <limits>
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

class Limb {
 public:
  Limb(const std::string& urdf_text, const Vec3& gravity_m_s2, const std::vector<Cut>& cuts) {
    pinocchio::urdf::buildModelFromXML(urdf_text, model);
    model.gravity = pinocchio::Motion(gravity_m_s2, Vec3::Zero());
    data = Data(model);
    if (cuts.size() != 2) throw std::invalid_argument("the limb has 2 loop cuts, got " + std::to_string(cuts.size()));
    for (const Cut& c : cuts) {
      if (c.joint1 >= static_cast<JointIndex>(model.njoints) || c.joint2 >= static_cast<JointIndex>(model.njoints))
        throw std::invalid_argument("a loop cut names a joint the model does not have");
      anchors.emplace_back(model, c.joint1, c.placement1, c.joint2, c.placement2);
      anchor_data.push_back(anchors.back().createData());
    }
    if (model.nq != 15 || model.nv != 15)
      throw std::invalid_argument("the limb model must have 15 coordinates, got " + std::to_string(model.nq));
    jacobian = Mat12N::Zero(12, model.nv);
    twist = Mat12N::Zero(12, model.nv);
    block = Eigen::Matrix<double, 6, Eigen::Dynamic>::Zero(6, model.nv);
  }

  Limb(const Limb& other)
      : model(other.model), data(other.model), anchors(other.anchors), jacobian(other.jacobian),
        twist(other.twist), block(other.block) {
    for (const Anchor& a : anchors) anchor_data.push_back(a.createData());
  }

  int nq() const { return model.nq; }

  /// Move cut k's frame c1 (its placement in its joint's frame), e.g. the robot plane's height r1z.
  void set_cut_placement1(int k, const SE3& placement) {
    Anchor& a = anchors.at(k);
    anchors[k] = Anchor(model, a.joint1_id, placement, a.joint2_id, a.joint2_placement);
    anchor_data[k] = anchors[k].createData();
  }

  /// The 12 closure residuals at q (loop 1 then loop 2; linear m, angular rad), from forward kinematics.
  const Vec12& evaluate(const Vec& q) {
    pinocchio::forwardKinematics(model, data, q);
    place_cuts();
    return residual;
  }

  /// Only the relative-twist Jacobian (12, nq) at q: each cut's frame-2 twist relative to frame 1, in frame 1.
  const Mat12N& twist_jacobian(const Vec& q) {
    pinocchio::computeJointJacobians(model, data, q);
    place_cuts();
    for (int k = 0; k < 2; ++k) {
      block.setZero();
      anchors[k].jacobian(model, data, anchor_data[k], block);  // reads the cut's placement oMc1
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
    pinocchio::forwardKinematics(model, data, q, v, a);
    for (int k = 0; k < 2; ++k) {
      anchors[k].calc(model, data, anchor_data[k]);
      velocity_error.segment<6>(6 * k) = anchor_data[k].constraint_velocity_error;
      acceleration_error.segment<6>(6 * k) = anchor_data[k].constraint_acceleration_error;
    }
  }

  Model model;
  Data data;
  std::vector<Anchor> anchors;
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
      const Anchor& a = anchors[k];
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

}  // namespace limbmodel

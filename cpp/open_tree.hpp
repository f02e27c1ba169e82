// The cut tree's Pinocchio pass of the force analyses: per frame, the placements, the loop closures'
// relative-twist Jacobian, and rnea with the robot's load on the radius (both loops carrying nothing).
// What the Python side does with it (the loop wrenches, frame-0 joint wrenches, the load-sharing QP)
// is in limbmodel/physics/statics.py and sharing.py.
#pragma once

#include "limb.hpp"

namespace limbmodel {

/// Which joints the pass reads, and the load's point of application (see Statics in statics.py).
struct OpenTreeLayout {
  JointIndex radius_joint;       // the body the robot's load acts on (the radius, frame 7)
  Vec3 r7_BE;                    // J_B to the wrist J_E, in frame 7 (m)
  std::vector<JointIndex> wrench_joints;     // joints whose data.f is reported
  std::vector<JointIndex> placement_joints;  // joints whose placement oMi is reported
};

/// Outputs for n frames, row-major: torque (n, nv), local (n, nw, 6), placements (n, np, 4, 4), jacobian (n, 12, nv).
struct OpenTreeOutput {
  double* torque;
  double* local;
  double* placements;
  double* jacobian;  // nullptr: not wanted
};

/// One pass per frame k with evaluate[k] (all when evaluate is null); q (n, nq), Fd_N (n, 3) in frame 0,
/// Td7_Nm (n, 3) in frame 7, v and a (n, nv) or null (zero). Frames not evaluated are left as they are.
inline void open_tree(Workspace& ws, const OpenTreeLayout& lay, long n, const double* q, const double* Fd_N,
                      const double* Td7_Nm, const double* v, const double* a, const bool* evaluate,
                      const OpenTreeOutput& out) {
  const Model& model = ws.model();
  Data& data = ws.data;
  const int nq = model.nq, nv = model.nv;
  const long nw = static_cast<long>(lay.wrench_joints.size()), np = static_cast<long>(lay.placement_joints.size());
  std::vector<pinocchio::Force> fext(model.njoints, pinocchio::Force::Zero());
  const Vec zero = Vec::Zero(nv);
  Vec qk(nq), vk(nv), ak(nv);
  for (long k = 0; k < n; ++k) {
    if (evaluate != nullptr && !evaluate[k]) continue;
    qk = Eigen::Map<const Vec>(q + k * nq, nq);
    if (out.jacobian != nullptr) {
      const Mat12N& jt = ws.twist_jacobian(qk);
      Eigen::Map<Eigen::Matrix<double, 12, Eigen::Dynamic, Eigen::RowMajor>>(out.jacobian + k * 12 * nv, 12, nv) = jt;
    } else {
      pinocchio::forwardKinematics(model, data, qk);
    }
    const Vec3 f7 = data.oMi[lay.radius_joint].rotation().transpose() * Eigen::Map<const Vec3>(Fd_N + 3 * k);
    const Vec3 t7 = Eigen::Map<const Vec3>(Td7_Nm + 3 * k) + lay.r7_BE.cross(f7);
    fext[lay.radius_joint] = pinocchio::Force(f7, t7);
    if (v != nullptr) vk = Eigen::Map<const Vec>(v + k * nv, nv);
    if (a != nullptr) ak = Eigen::Map<const Vec>(a + k * nv, nv);
    const Vec& tau = pinocchio::rnea(model, data, qk, v != nullptr ? vk : zero, a != nullptr ? ak : zero, fext);
    Eigen::Map<Vec>(out.torque + k * nv, nv) = tau;
    for (long i = 0; i < nw; ++i)
      Eigen::Map<Vec6>(out.local + (k * nw + i) * 6) = data.f[lay.wrench_joints[i]].toVector();
    for (long i = 0; i < np; ++i)
      Eigen::Map<Eigen::Matrix<double, 4, 4, Eigen::RowMajor>>(out.placements + (k * np + i) * 16) =
          data.oMi[lay.placement_joints[i]].toHomogeneousMatrix();
  }
}

}  // namespace limbmodel

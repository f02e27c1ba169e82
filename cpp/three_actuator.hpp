// The three-actuator analysis's loop wrenches, frame by frame, from the cut tree's Pinocchio pass:
// J_fᵀ λ = τ_f on the 12 frictionless coordinates, then the actuators' efforts τ_a − J_aᵀ λ, and the
// conditioning of J_f (docs/conventions.md, "Three-actuator analysis"). How λ enters the joint wrenches is in
// limbmodel/physics/statics.py.
#pragma once

#include "limb.hpp"

namespace limbmodel {

/// Inf-norm (largest absolute row sum) of a 12×12 matrix.
inline double norm_inf(const Mat12& a) { return a.cwiseAbs().rowwise().sum().maxCoeff(); }

/// For n frames: jacobian (n, 12, nv) row-major, torque (n, nv), generalized_force (n, nv) or null (zero).
/// Writes efforts (n, 3), lam (n, 12), cond (n) scaled by `scale` (12×12, unit-free) and cond_si (n) unscaled.
/// A frame with a non-finite input stays NaN; an exactly singular J_f gets cond = cond_si = inf and NaN λ.
inline void loop_wrenches(long n, int nv, const double* jacobian, const double* torque, const double* generalized_force,
                          const std::array<int, 12>& free, const std::array<int, 3>& actuated, const Mat12& scale,
                          double* efforts, double* lam, double* cond, double* cond_si) {
  using RowJ = Eigen::Matrix<double, 12, Eigen::Dynamic, Eigen::RowMajor>;
  Mat12 jf;
  Vec12 rhs;
  for (long k = 0; k < n; ++k) {
    const Eigen::Map<const RowJ> j(jacobian + k * 12 * nv, 12, nv);
    const Eigen::Map<const Vec> tau(torque + k * nv, nv);
    for (int c = 0; c < 12; ++c) {
      jf.col(c) = j.col(free[c]);
      rhs[c] = tau[free[c]] - (generalized_force != nullptr ? generalized_force[k * nv + free[c]] : 0.0);
    }
    if (!jf.allFinite()) continue;  // not evaluated: NaN throughout (a non-finite load gives non-finite λ)
    const LU12 lu(jf);
    if (lu.singular) {
      cond[k] = cond_si[k] = Inf;
      continue;
    }
    const Mat12 inverse = lu.lu.inverse();
    cond_si[k] = norm_inf(jf) * norm_inf(inverse);
    cond[k] = norm_inf(jf.cwiseProduct(scale)) * norm_inf(inverse.cwiseQuotient(scale.transpose()));
    const Vec12 l = inverse.transpose() * rhs;  // J_fᵀ λ = τ_f
    Eigen::Map<Vec12>(lam + 12 * k) = l;
    for (int i = 0; i < 3; ++i) efforts[3 * k + i] = tau[actuated[i]] - j.col(actuated[i]).dot(l);
  }
}

}  // namespace limbmodel

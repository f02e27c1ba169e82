// Closed-loop velocities and accelerations at solved configurations, given the locked coordinates'
// rates: J_free q̇_free = −J_locked q̇_locked, then J_free q̈_free = −(J q̈ + J̇ q̇ at q̈_free = 0), with the
// drift from Pinocchio's FrameAnchor constraint. The input splines and filters are in limbmodel/physics/rates.py.
#pragma once

#include "limb.hpp"

namespace limbmodel {

/// Closed-loop rates at n closed configurations (RatesSolver in rates.py): q̇ and q̈ (n, nv) with the locked
/// coordinates' rates prescribed (n, 3 each), and the max-abs J q̇ and J q̈ + J̇ q̇ of both loops (n each).
inline void closed_loop_rates(Workspace& ws, const std::array<int, 3>& locked, const std::array<int, 12>& free, long n,
                              const double* q, const double* locked_velocity, const double* locked_acceleration,
                              double* velocity, double* acceleration, double* velocity_residual,
                              double* acceleration_residual) {
  const int nq = ws.model().nq, nv = ws.model().nv;
  Vec qk(nq), vk(nv), ak(nv);
  Vec12 velocity_error, acceleration_error;
  Mat12 jf;
  for (long k = 0; k < n; ++k) {
    qk = Eigen::Map<const Vec>(q + k * nq, nq);
    const Mat12N& jt = ws.twist_jacobian(qk);
    Vec12 rhs = Vec12::Zero();
    vk.setZero();
    ak.setZero();
    for (int i = 0; i < 3; ++i) {
      vk[locked[i]] = locked_velocity[3 * k + i];
      ak[locked[i]] = locked_acceleration[3 * k + i];
      rhs -= jt.col(locked[i]) * vk[locked[i]];
    }
    for (int c = 0; c < 12; ++c) jf.col(c) = jt.col(free[c]);
    const LU12 lu(jf);
    const Vec12 v_free = lu.solve(rhs);
    for (int c = 0; c < 12; ++c) vk[free[c]] = v_free[c];
    ws.constraint_errors(qk, vk, ak, velocity_error, acceleration_error);  // J a + J̇ v with a_free = 0
    const Vec12 a_free = lu.solve(-acceleration_error);
    for (int c = 0; c < 12; ++c) ak[free[c]] = a_free[c];
    // The residuals at the solution: J q̇, and J q̈ + J̇ q̇, which is affine in q̈ (the error at a_free = 0
    // plus J_free a_free). Both are exact; the tests check them against Pinocchio re-run at (q, q̇, q̈).
    velocity_error.noalias() = jt * vk;
    acceleration_error.noalias() += jf * a_free;
    Eigen::Map<Vec>(velocity + k * nv, nv) = vk;
    Eigen::Map<Vec>(acceleration + k * nv, nv) = ak;
    velocity_residual[k] = max_abs(velocity_error);
    acceleration_residual[k] = max_abs(acceleration_error);
  }
}

}  // namespace limbmodel

// The displacement analysis: the 12 closure equations solved for the 12 free coordinates with 3
// locked, frame by frame along one assembly branch. The algorithm is described, and its settings
// defined, in limbmodel/physics/kinematics.py and docs/conventions.md ("The assembly branch and the natural posture"); this is
// its only implementation.
#pragma once

#include <cmath>
#include <functional>
#include <mutex>
#include <optional>

#include "limb.hpp"

namespace limbmodel {

enum FrameStatus : int { OK = 0, NO_CONVERGENCE = 1, UNREACHABLE = 2, BRANCH_JUMP = 3 };

/// Newton and continuation settings: SolverSettings in kinematics.py defines them and their defaults.
struct Settings {
  double tolerance;
  int max_iterations;
  int max_backtracks;
  double max_input_step;
  double min_input_step;
  double max_input_path;
  double max_deviation_ratio;
  double deviation_floor;
  int max_substeps;
};

/// How the coordinates split and scale: set up by DisplacementSolver in kinematics.py.
struct Layout {
  std::array<int, 3> locked;           // indices in q of the locked coordinates
  std::array<int, 12> free;            // the others, in q's order
  Vec q_scale;                         // (nq) a change of q times this is unit-free (rad, or units of L)
  std::vector<int> free_angles;        // indices in q of the free angles (wrapped by 2π)
  Mat12 jacobian_scale;                // unit-free scaling of the free Jacobian columns (conditioning)
  std::optional<std::array<int, 2>> wrist_xy;  // positions of r1x, r1y among the locked, when both are
  double reach_m;                      // humerus + radius (m)
  double r1z_m;                        // robot plane height (m)
};

/// One frame's solve: q (Pinocchio order), max-abs residual, Newton iterations, status, unit-free cond.
struct FrameResult {
  Vec q;
  double residual;
  int iterations;
  int status;
  double cond = NaN;
};

class Displacement {
 public:
  static constexpr double REUSE_CONTRACTION = 100.0;

  /// A solver with a workspace of its own on the limb's current shared state (cuts as they are now).
  Displacement(const Limb& limb, Layout layout, Settings settings)
      : ws_(limb.shared()), lay_(std::move(layout)), s_(settings), q0_(Vec::Zero(ws_.nq())) {}

  /// Held by every call: one thread at a time uses this solver's workspace and continuation state.
  std::mutex& mutex() { return mutex_; }

  /// Newton alone from q_guess with the locked coordinates set to `values`: no factors handed over.
  FrameResult solve_afresh(const Vec& q_guess, const Eigen::Vector3d& values) {
    have_lu_ = false;
    return solve(q_guess, values);
  }

  /// Newton from q_guess with the locked coordinates set to `values`, reusing the current factors.
  FrameResult solve(const Vec& q_guess, const Eigen::Vector3d& values) {
    Vec q = q_guess;
    for (int i = 0; i < 3; ++i) q[lay_.locked[i]] = values[i];
    if (!reachable(values)) return {q, max_abs(ws_.evaluate(q)), 0, UNREACHABLE};
    return newton(q);
  }

  bool reachable(const Eigen::Vector3d& values) const {
    if (!lay_.wrist_xy) return true;
    const double x = values[(*lay_.wrist_xy)[0]], y = values[(*lay_.wrist_xy)[1]];
    return !(x * x + y * y + lay_.r1z_m * lay_.r1z_m > lay_.reach_m * lay_.reach_m);
  }

  /// Unit-free conditioning of free closure Jacobian columns jf (inf if singular).
  double conditioning(const Mat12& jf) const { return scaled_cond(jf, LU12(jf), lay_.jacobian_scale); }

  /// (free, locked) columns of the relative-twist Jacobian at a closed q.
  void closed_jacobian(const Vec& q, Mat12& jf, Eigen::Matrix<double, 12, 3>& jl) {
    const Mat12N& jt = ws_.twist_jacobian(q);
    for (int c = 0; c < 12; ++c) jf.col(c) = jt.col(lay_.free[c]);
    for (int c = 0; c < 3; ++c) jl.col(c) = jt.col(lay_.locked[c]);
  }

  // --- continuation (BranchTracker in kinematics.py) ---

  /// Forget the anchor; the next frame is solved by Newton alone from q0.
  void reset(const Vec& q0) {
    q0_ = q0;
    anchor_.reset();
  }

  /// Make the closed posture near q_guess at `values` the first anchor; false (no anchor) if it does not close.
  bool start_at(const Vec& q_guess, const Eigen::Vector3d& values) {
    anchor_.reset();
    return first_anchor(q_guess, values).status == OK;
  }

  int nq() const { return ws_.nq(); }

  /// The next frame; on OK it becomes the anchor of the frames that follow.
  FrameResult step(const Eigen::Vector3d& values) {
    if (!std::isfinite(values.sum())) return failed(NO_CONVERGENCE, NaN, 0);
    FrameResult sol = anchor_ ? continue_to(values) : first_anchor(q0_, values);
    if (sol.status != OK) return failed(sol.status, sol.residual, sol.iterations);
    sol.cond = anchor_->cond;
    return sol;
  }

 private:
  struct AnchorState {
    Vec q;
    Eigen::Vector3d values;
    LU12 lu;
    Mat12 jf;
    Eigen::Matrix<double, 12, 3> jl;
    double cond;
  };

  // --- Newton ---

  void refresh(const Vec& q) {
    const Mat12N& j = ws_.evaluate_with_jacobian(q);
    for (int c = 0; c < 12; ++c) jf_.col(c) = j.col(lay_.free[c]);
    lu_ = LU12(jf_);
    have_lu_ = true;
  }

  Vec12 newton_step(const Vec12& r) const { return lu_.singular ? damped_step(jf_, r) : Vec12(-lu_.solve(r)); }

  static Vec12 damped_step(const Mat12& jf, const Vec12& r) {
    const Vec12 g = jf.transpose() * r;
    const double mu = std::max(1e-12, r.squaredNorm());
    const Mat12 normal = jf.transpose() * jf + mu * Mat12::Identity();
    return -normal.partialPivLu().solve(g);
  }

  double try_step(const Vec& q, const Vec12& step, double alpha, Vec& q_try, Vec12& r_try) {
    q_try = q;
    for (int c = 0; c < 12; ++c) q_try[lay_.free[c]] += alpha == 1.0 ? step[c] : alpha * step[c];
    r_try = ws_.evaluate(q_try);
    return r_try.squaredNorm();
  }

  FrameResult newton(Vec q) {
    Vec12 r = ws_.evaluate(q);
    double norm2 = r.squaredNorm();
    Vec q_try(q.size());
    Vec12 r_try;
    for (int it = 0; it <= s_.max_iterations; ++it) {
      const double err = max_abs(r);
      if (!std::isfinite(err)) {
        have_lu_ = false;
        return {q, err, it, NO_CONVERGENCE};
      }
      if (err <= s_.tolerance) return {q, err, it, OK};
      if (it == s_.max_iterations) break;
      bool accepted = false;
      double n_try = Inf;
      if (have_lu_) {  // reuse the factors while they contract the residual fast
        n_try = try_step(q, newton_step(r), 1.0, q_try, r_try);
        accepted = n_try * REUSE_CONTRACTION * REUSE_CONTRACTION <= norm2;
      }
      if (!accepted) {
        refresh(q);
        const Vec12 step = newton_step(r);
        double alpha = 1.0;
        for (int b = 0; b <= s_.max_backtracks; ++b) {
          n_try = try_step(q, step, alpha, q_try, r_try);
          if (n_try <= (1.0 - 1e-4 * alpha) * norm2) {
            accepted = true;
            break;
          }
          alpha *= 0.5;
        }
      }
      if (!accepted) {
        n_try = try_step(q, damped_step(jf_, r), 1.0, q_try, r_try);
        if (!(n_try < norm2)) {  // a stall (a reachable wrist, e.g. past a fold): not 'unreachable'
          have_lu_ = false;
          return {q, err, it, NO_CONVERGENCE};
        }
      }
      q.swap(q_try);
      r = r_try;
      norm2 = n_try;
    }
    have_lu_ = false;
    return {q, max_abs(r), s_.max_iterations, NO_CONVERGENCE};
  }

  // --- continuation ---

  double scaled_size(const Vec& dq) const { return max_abs(dq.cwiseProduct(lay_.q_scale)); }

  double input_size(const Eigen::Vector3d& dv) const {
    double m = 0.0;
    for (int i = 0; i < 3; ++i) m = std::max(m, std::abs(dv[i]) * lay_.q_scale[lay_.locked[i]]);
    return std::isfinite(dv.sum()) ? m : NaN;
  }

  void wrap_angles_near(Vec& q, const Vec& target) const {
    for (int i : lay_.free_angles) q[i] += TWO_PI * std::nearbyint((target[i] - q[i]) / TWO_PI);
  }

  FrameResult failed(int status, double residual, int iterations) {
    if (anchor_) {
      lu_ = anchor_->lu;
      jf_ = anchor_->jf;
      have_lu_ = true;
    } else {
      have_lu_ = false;
    }
    if (status == BRANCH_JUMP) residual = NaN;  // it closed, on another branch: no valid-looking residual
    return {Vec::Constant(ws_.nq(), NaN), residual, iterations, status};
  }

  void set_anchor(const Vec& q, const Eigen::Vector3d& values) {
    AnchorState a;
    a.q = q;
    a.values = values;
    closed_jacobian(q, a.jf, a.jl);
    a.lu = LU12(a.jf);
    a.cond = scaled_cond(a.jf, a.lu, lay_.jacobian_scale);
    lu_ = a.lu;
    jf_ = a.jf;
    have_lu_ = true;
    anchor_ = std::move(a);
  }

  FrameResult first_anchor(const Vec& q_guess, const Eigen::Vector3d& values) {
    have_lu_ = false;
    FrameResult sol = solve(q_guess, values);
    if (sol.status == OK) {
      for (int i : lay_.free_angles) sol.q[i] -= TWO_PI * std::nearbyint(sol.q[i] / TWO_PI);
      set_anchor(sol.q, values);
    }
    return sol;
  }

  FrameResult continue_to(const Eigen::Vector3d& v_b) {
    const AnchorState& a = *anchor_;
    if (!reachable(v_b)) return solve(a.q, v_b);  // 'unreachable' at once, residual at the anchor's posture
    const Eigen::Vector3d dv = v_b - a.values;
    const double dist = input_size(dv);
    if (!(dist <= s_.max_input_path)) return {a.q, NaN, 0, NO_CONVERGENCE};
    const double h_max = dist <= s_.max_input_step ? 1.0 : s_.max_input_step / dist;
    const double h_min = dist > 0 ? std::min(1.0, s_.min_input_step / dist) : 1.0;
    double h = h_max, t = 0.0;
    Vec q = a.q;
    Eigen::Vector3d v = a.values;
    LU12 lu = a.lu;
    Mat12 jf = a.jf;
    Eigen::Matrix<double, 12, 3> jl = a.jl;
    int iterations = 0;
    for (int sub = 0; sub < s_.max_substeps; ++sub) {
      const double t_new = std::min(1.0, t + h);
      const Eigen::Vector3d v_new = t_new == 1.0 ? v_b : Eigen::Vector3d(a.values + t_new * dv);
      const Eigen::Vector3d step_v = v_new - v;
      Vec pred = q;
      if (!lu.singular) {  // first-order (tangent) prediction: dq_free = -Jf⁻¹ J_locked dv
        const Vec12 dq = lu.solve(jl * step_v);
        for (int c = 0; c < 12; ++c) pred[lay_.free[c]] -= dq[c];
      }
      for (int i = 0; i < 3; ++i) pred[lay_.locked[i]] = v_new[i];
      lu_ = lu;  // every attempt starts from the Newton matrix at q
      jf_ = jf;
      have_lu_ = true;
      FrameResult sol = newton(pred);
      iterations += sol.iterations;
      const bool closed = sol.status == OK;
      if (closed) {
        const double allowed = s_.max_deviation_ratio * (t_new - t) * dist + s_.deviation_floor;
        double deviation = scaled_size(sol.q - pred);
        if (deviation > allowed) {  // perhaps the same posture with an angle 360° away
          wrap_angles_near(sol.q, pred);
          deviation = scaled_size(sol.q - pred);
        }
        if (deviation <= allowed) {
          q = sol.q;
          v = v_new;
          t = t_new;
          if (t == 1.0) {
            set_anchor(q, v_b);
            return {q, sol.residual, iterations, OK};
          }
          closed_jacobian(q, jf, jl);
          lu = LU12(jf);
          h = std::min(2.0 * h, h_max);
          continue;
        }
      }
      if (h <= h_min) return {a.q, sol.residual, iterations, closed ? BRANCH_JUMP : NO_CONVERGENCE};
      h = std::max(0.5 * h, h_min);
    }
    return {a.q, NaN, iterations, NO_CONVERGENCE};
  }

  Workspace ws_;
  std::mutex mutex_;
  Layout lay_;
  Settings s_;
  Vec q0_;
  std::optional<AnchorState> anchor_;
  LU12 lu_;
  Mat12 jf_ = Mat12::Zero();
  bool have_lu_ = false;
};

}  // namespace limbmodel

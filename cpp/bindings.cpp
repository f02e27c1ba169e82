// limbmodel._kernel: the per-frame solvers of limbmodel, on the Pinocchio they were compiled against.
// Arrays cross as float64 NumPy arrays in SI units and Pinocchio's coordinate order.
#include <algorithm>
#include <optional>
#include <tuple>
#include <vector>

#include <nanobind/eigen/dense.h>
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/array.h>
#include <nanobind/stl/optional.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/tuple.h>
#include <nanobind/stl/vector.h>

#include "displacement.hpp"
#include "limb.hpp"
#include "open_tree.hpp"
#include "rates.hpp"
#include "three_actuator.hpp"

namespace nb = nanobind;
using namespace nb::literals;
using namespace limbmodel;

namespace {

template <typename T>
using Array = nb::ndarray<nb::numpy, T>;
using In1 = nb::ndarray<const double, nb::ndim<1>, nb::c_contig, nb::device::cpu>;
using In2 = nb::ndarray<const double, nb::ndim<2>, nb::c_contig, nb::device::cpu>;
using In3 = nb::ndarray<const double, nb::ndim<3>, nb::c_contig, nb::device::cpu>;
using InMask = nb::ndarray<const bool, nb::ndim<1>, nb::c_contig, nb::device::cpu>;
using RowMat4 = Eigen::Matrix<double, 4, 4, Eigen::RowMajor>;

/// A new NumPy array of the given shape, every element `fill`.
template <typename T>
Array<T> new_array(std::vector<size_t> shape, T fill) {
  size_t size = 1;
  for (size_t s : shape) size *= s;
  T* data = new T[std::max<size_t>(size, 1)];
  std::fill(data, data + size, fill);
  nb::capsule owner(data, [](void* p) noexcept { delete[] static_cast<T*>(p); });
  return Array<T>(data, shape.size(), shape.data(), owner);
}

SE3 to_se3(const Eigen::Matrix4d& h) { return SE3(h.topLeftCorner<3, 3>(), h.topRightCorner<3, 1>()); }

void check_rows(const char* name, size_t rows, size_t cols, size_t n, size_t width) {
  if (rows != n || cols != width)
    throw std::invalid_argument(std::string(name) + " must be (" + std::to_string(n) + ", " + std::to_string(width) +
                                "), got (" + std::to_string(rows) + ", " + std::to_string(cols) + ")");
}

const char* const STATUS_NAMES[] = {"ok", "no_convergence", "unreachable", "branch_jump"};

nb::tuple frame_tuple(const FrameResult& r) {
  return nb::make_tuple(r.q, r.residual, r.iterations, STATUS_NAMES[r.status], r.cond);
}

}  // namespace

NB_MODULE(_kernel, m) {
  m.doc() = "limbmodel's compiled per-frame solvers (displacement, cut-tree statics, rates).";
  m.attr("PINOCCHIO_VERSION") = PINOCCHIO_VERSION;
  m.attr("STATUS_NAMES") = nb::make_tuple("ok", "no_convergence", "unreachable", "branch_jump");

  nb::class_<Limb>(m, "Limb", "The open tree from URDF text, with gravity (m/s²) and two loop cuts.")
      .def(
          "__init__",
          [](Limb* self, const std::string& urdf_text, const Vec3& gravity,
             const std::vector<std::tuple<size_t, Eigen::Matrix4d, size_t, Eigen::Matrix4d>>& cuts) {
            std::vector<Cut> c;
            for (const auto& [j1, m1, j2, m2] : cuts) c.push_back({j1, to_se3(m1), j2, to_se3(m2)});
            new (self) Limb(urdf_text, gravity, c);
          },
          "urdf_text"_a, "gravity"_a, "cuts"_a,
          "cuts: (joint1 id, placement1 4×4, joint2 id, placement2 4×4) of each loop, c1 then c2.")
      .def("copy", [](const Limb& self) { return new Limb(self); }, "An independent copy (own Data).")
      .def_prop_ro("nq", &Limb::nq)
      .def_prop_ro("njoints", [](const Limb& self) { return self.model.njoints; })
      .def(
          "set_cut_placement1",
          [](Limb& self, int k, const Eigen::Matrix4d& h) {
            if (k < 0 || k > 1) throw std::out_of_range("loop cut index must be 0 or 1");
            self.set_cut_placement1(k, to_se3(h));
          },
          "k"_a, "placement"_a, "Move cut k's frame c1 (4×4 in its joint's frame, m).")
      .def(
          "closure_residual", [](Limb& self, const Vec& q) -> Vec12 { return self.evaluate(q); }, "q"_a,
          "The 12 closure residuals at q: loop 1 then loop 2, each (linear m, angular rad).")
      .def(
          "closure_jacobian", [](Limb& self, const Vec& q) -> Eigen::MatrixXd { return self.evaluate_with_jacobian(q); },
          "q"_a, "Exact Jacobian (12, nq) of closure_residual at q.")
      .def(
          "closure_terms",
          [](Limb& self, const Vec& q) {
            const Eigen::MatrixXd jacobian = self.evaluate_with_jacobian(q);  // also sets the residual and twist
            return nb::make_tuple(Vec12(self.residual), jacobian, Eigen::MatrixXd(self.twist));
          },
          "q"_a, "(closure_residual, closure_jacobian, twist_jacobian) at q from one Pinocchio pass.")
      .def(
          "twist_jacobian", [](Limb& self, const Vec& q) -> Eigen::MatrixXd { return self.twist_jacobian(q); }, "q"_a,
          "Relative-twist Jacobian (12, nq) of both cuts at q (frame 2's twist relative to frame 1, in frame 1).");

  nb::class_<Displacement>(m, "Displacement", "Newton and branch-tracking continuation of the closure.")
      .def(
          "__init__",
          [](Displacement* self, Limb& limb, const std::array<int, 3>& locked, const std::array<int, 12>& free,
             const Vec& q_scale, const std::vector<int>& free_angles, const Mat12& jacobian_scale,
             std::optional<std::array<int, 2>> wrist_xy, double reach_m, double r1z_m, double tolerance,
             int max_iterations, int max_backtracks, double max_input_step, double min_input_step,
             double max_input_path, double max_deviation_ratio, double deviation_floor, int max_substeps) {
            const int nq = limb.nq();
            for (int i : locked)
              if (i < 0 || i >= nq) throw std::out_of_range("locked index out of range");
            for (int i : free)
              if (i < 0 || i >= nq) throw std::out_of_range("free index out of range");
            if (q_scale.size() != nq) throw std::invalid_argument("q_scale must have nq entries");
            Layout lay{locked, free, q_scale, free_angles, jacobian_scale, wrist_xy, reach_m, r1z_m};
            Settings s{tolerance,      max_iterations,      max_backtracks,  max_input_step, min_input_step,
                       max_input_path, max_deviation_ratio, deviation_floor, max_substeps};
            new (self) Displacement(limb, lay, s);
          },
          "limb"_a, "locked"_a, "free"_a, "q_scale"_a, "free_angles"_a, "jacobian_scale"_a, "wrist_xy"_a.none(),
          "reach_m"_a, "r1z_m"_a, "tolerance"_a, "max_iterations"_a, "max_backtracks"_a, "max_input_step"_a,
          "min_input_step"_a, "max_input_path"_a, "max_deviation_ratio"_a, "deviation_floor"_a, "max_substeps"_a,
          nb::keep_alive<1, 2>())
      .def(
          "solve",
          [](Displacement& self, const Vec& q_guess, const Eigen::Vector3d& values) {
            return frame_tuple(self.solve_afresh(q_guess, values));
          },
          "q_guess"_a, "values"_a, "Newton alone: (q, residual, iterations, status, cond=nan).")
      .def("reset", &Displacement::reset, "q0"_a, "Forget the anchor; the next frame is solved from q0.")
      .def("start_at", &Displacement::start_at, "q_guess"_a, "values"_a)
      .def("has_anchor", &Displacement::has_anchor)
      .def("reachable", &Displacement::reachable, "values"_a,
           "False only when r1x and r1y are locked and put the wrist beyond humerus + radius.")
      .def(
          "step", [](Displacement& self, const Eigen::Vector3d& values) { return frame_tuple(self.step(values)); },
          "values"_a, "The next frame, continued from the anchor: (q, residual, iterations, status, cond).")
      .def(
          "run",
          [](Displacement& self, In2 values, std::optional<nb::callable> progress, long progress_every) {
            const size_t n = values.shape(0);
            if (values.shape(1) != 3) throw std::invalid_argument("values must be (N, 3)");
            const int nq = self.nq();
            auto q = new_array<double>({n, static_cast<size_t>(nq)}, NaN);
            auto residual = new_array<double>({n}, NaN);
            auto cond = new_array<double>({n}, NaN);
            auto status = new_array<int8_t>({n}, 0);
            auto iterations = new_array<int64_t>({n}, 0);
            const double* v = values.data();
            for (size_t k = 0; k < n; ++k) {
              const FrameResult r = self.step(Eigen::Map<const Eigen::Vector3d>(v + 3 * k));
              residual.data()[k] = r.residual;
              status.data()[k] = static_cast<int8_t>(r.status);
              iterations.data()[k] = r.iterations;
              if (r.status == OK) {
                std::copy(r.q.data(), r.q.data() + nq, q.data() + k * nq);
                cond.data()[k] = r.cond;
              }
              if (progress && ((k + 1) % progress_every == 0 || k + 1 == n)) (*progress)(k + 1, n);
            }
            return nb::make_tuple(q, residual, status, iterations, cond);
          },
          "values"_a, "progress"_a.none() = nb::none(), "progress_every"_a = 256,
          "Every frame of values (N, 3) by step(): (q (N, nq), residual, status codes (index into STATUS_NAMES),\n"
          "iterations, cond). progress(done, N) is called every progress_every frames and at the end.")
      .def("conditioning", &Displacement::conditioning, "jf"_a)
      .def(
          "closed_jacobian",
          [](Displacement& self, const Vec& q) {
            Mat12 jf;
            Eigen::Matrix<double, 12, 3> jl;
            self.closed_jacobian(q, jf, jl);
            return nb::make_tuple(jf, jl);
          },
          "q"_a, "(free (12, 12), locked (12, 3)) columns of the relative-twist Jacobian at a closed q.");

  m.def(
      "open_tree",
      [](Limb& limb, size_t radius_joint, const Vec3& r7_BE, const std::vector<size_t>& wrench_joints,
         const std::vector<size_t>& placement_joints, In2 q, In2 Fd_N, In2 Td7_Nm, std::optional<In2> v,
         std::optional<In2> a, std::optional<InMask> evaluate, bool with_jacobian) {
        const size_t n = q.shape(0), nq = limb.nq(), nv = limb.model.nv;
        check_rows("q", q.shape(0), q.shape(1), n, nq);
        check_rows("Fd_N", Fd_N.shape(0), Fd_N.shape(1), n, 3);
        check_rows("Td7_Nm", Td7_Nm.shape(0), Td7_Nm.shape(1), n, 3);
        if (v) check_rows("velocities", v->shape(0), v->shape(1), n, nv);
        if (a) check_rows("accelerations", a->shape(0), a->shape(1), n, nv);
        if (evaluate && evaluate->shape(0) != n) throw std::invalid_argument("frames must have one entry per frame");
        for (size_t j : wrench_joints)
          if (j >= static_cast<size_t>(limb.model.njoints)) throw std::out_of_range("wrench joint out of range");
        for (size_t j : placement_joints)
          if (j >= static_cast<size_t>(limb.model.njoints)) throw std::out_of_range("placement joint out of range");
        if (radius_joint >= static_cast<size_t>(limb.model.njoints)) throw std::out_of_range("radius joint");
        OpenTreeLayout lay{radius_joint, r7_BE, {wrench_joints.begin(), wrench_joints.end()},
                           {placement_joints.begin(), placement_joints.end()}};
        auto torque = new_array<double>({n, nv}, NaN);
        auto local = new_array<double>({n, wrench_joints.size(), 6}, NaN);
        auto placements = new_array<double>({n, placement_joints.size(), 4, 4}, NaN);
        std::optional<Array<double>> jacobian;
        if (with_jacobian) jacobian = new_array<double>({n, 12, nv}, NaN);
        OpenTreeOutput out{torque.data(), local.data(), placements.data(), with_jacobian ? jacobian->data() : nullptr};
        open_tree(limb, lay, static_cast<long>(n), q.data(), Fd_N.data(), Td7_Nm.data(), v ? v->data() : nullptr,
                  a ? a->data() : nullptr, evaluate ? evaluate->data() : nullptr, out);
        return nb::make_tuple(torque, local, placements, jacobian);
      },
      "limb"_a, "radius_joint"_a, "r7_BE"_a, "wrench_joints"_a, "placement_joints"_a, "q"_a, "Fd_N"_a, "Td7_Nm"_a,
      "velocities"_a.none(), "accelerations"_a.none(), "frames"_a.none(), "with_jacobian"_a,
      "The cut tree of n frames: (torque (n, nv), data.f of wrench_joints (n, nw, 6), placements of\n"
      "placement_joints (n, np, 4, 4), relative-twist Jacobian (n, 12, nv) or None); NaN where frames is False.");

  m.def(
      "loop_wrenches",
      [](In3 jacobian, In2 torque, std::optional<In2> generalized_force, const std::array<int, 12>& free,
         const std::array<int, 3>& actuated, const Mat12& scale) {
        const size_t n = jacobian.shape(0), nv = jacobian.shape(2);
        if (jacobian.shape(1) != 12) throw std::invalid_argument("jacobian must be (n, 12, nv)");
        check_rows("torque", torque.shape(0), torque.shape(1), n, nv);
        if (generalized_force)
          check_rows("generalized_forces", generalized_force->shape(0), generalized_force->shape(1), n, nv);
        for (int i : free)
          if (i < 0 || i >= static_cast<int>(nv)) throw std::out_of_range("free index out of range");
        for (int i : actuated)
          if (i < 0 || i >= static_cast<int>(nv)) throw std::out_of_range("actuated index out of range");
        auto efforts = new_array<double>({n, 3}, NaN);
        auto lam = new_array<double>({n, 12}, NaN);
        auto cond = new_array<double>({n}, NaN);
        auto cond_si = new_array<double>({n}, NaN);
        loop_wrenches(static_cast<long>(n), static_cast<int>(nv), jacobian.data(), torque.data(),
                      generalized_force ? generalized_force->data() : nullptr, free, actuated, scale, efforts.data(),
                      lam.data(), cond.data(), cond_si.data());
        return nb::make_tuple(efforts, lam, cond, cond_si);
      },
      "jacobian"_a, "torque"_a, "generalized_forces"_a.none(), "free"_a, "actuated"_a, "scale"_a,
      "Three-actuator loop wrenches of n frames: (efforts (n, 3), lambda (n, 12), cond (n), cond_si (n)) from the\n"
      "cut tree's relative-twist Jacobian (n, 12, nv) and torque (n, nv); NaN where not finite, inf cond if singular.");

  m.def(
      "closed_loop_rates",
      [](Limb& limb, const std::array<int, 3>& locked, const std::array<int, 12>& free, In2 q, In2 locked_velocity,
         In2 locked_acceleration) {
        const size_t n = q.shape(0), nq = limb.nq(), nv = limb.model.nv;
        check_rows("q", q.shape(0), q.shape(1), n, nq);
        check_rows("locked_velocity", locked_velocity.shape(0), locked_velocity.shape(1), n, 3);
        check_rows("locked_acceleration", locked_acceleration.shape(0), locked_acceleration.shape(1), n, 3);
        for (int i : locked)
          if (i < 0 || i >= static_cast<int>(nq)) throw std::out_of_range("locked index out of range");
        for (int i : free)
          if (i < 0 || i >= static_cast<int>(nq)) throw std::out_of_range("free index out of range");
        auto velocity = new_array<double>({n, nv}, NaN);
        auto acceleration = new_array<double>({n, nv}, NaN);
        auto velocity_residual = new_array<double>({n}, NaN);
        auto acceleration_residual = new_array<double>({n}, NaN);
        closed_loop_rates(limb, locked, free, static_cast<long>(n), q.data(), locked_velocity.data(),
                          locked_acceleration.data(), velocity.data(), acceleration.data(), velocity_residual.data(),
                          acceleration_residual.data());
        return nb::make_tuple(velocity, acceleration, velocity_residual, acceleration_residual);
      },
      "limb"_a, "locked"_a, "free"_a, "q"_a, "locked_velocity"_a, "locked_acceleration"_a,
      "Closed-loop q̇, q̈ (n, nv) and the max-abs velocity and acceleration residuals (n) of both loops.");

}

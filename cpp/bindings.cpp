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
// Arrays of float64 (another real dtype or a non-contiguous array is converted by a copy) of any number of
// dimensions: the shape is checked here, so that a wrong one is a ShapeError naming the argument.
using In = nb::ndarray<const double, nb::c_contig, nb::device::cpu>;
using InMask = nb::ndarray<const bool, nb::c_contig, nb::device::cpu>;
using RowMat4 = Eigen::Matrix<double, 4, 4, Eigen::RowMajor>;
using RowMat12 = Eigen::Matrix<double, 12, 12, Eigen::RowMajor>;

/// A new NumPy array of the given shape, every element `fill` (the GIL must be held).
template <typename T>
Array<T> new_array(std::vector<size_t> shape, T fill) {
  size_t size = 1;
  for (size_t s : shape) size *= s;
  T* data = new T[std::max<size_t>(size, 1)];
  std::fill(data, data + size, fill);
  nb::capsule owner(data, [](void* p) noexcept { delete[] static_cast<T*>(p); });
  return Array<T>(data, shape.size(), shape.data(), owner);
}

template <typename A>
std::string shape_text(const A& a) {
  std::string s = "(";
  for (size_t i = 0; i < a.ndim(); ++i) s += (i ? ", " : "") + std::to_string(a.shape(i));
  return s + (a.ndim() == 1 ? ",)" : ")");
}

/// Refuse `a` unless its shape is `expected` (-1: any length); `shape` is how the message names it, e.g. "(N, 3)".
template <typename A>
void expect(const char* name, const A& a, std::initializer_list<long> expected, const std::string& shape) {
  bool ok = a.ndim() == expected.size();
  size_t i = 0;
  for (long e : expected) {
    if (ok && e >= 0 && a.shape(i) != static_cast<size_t>(e)) ok = false;
    ++i;
  }
  if (!ok) throw ShapeError(std::string(name) + " must be an array of shape " + shape + ", got " + shape_text(a));
}

std::string dims(std::initializer_list<std::string> parts) {
  std::string s = "(";
  size_t i = 0;
  for (const auto& p : parts) s += (i++ ? ", " : "") + p;
  return s + (parts.size() == 1 ? ",)" : ")");
}

/// A (n,) array as a vector; n is named `what` in the message (e.g. "nq = 15").
Vec vector_arg(const char* name, const In& a, long n, const std::string& what) {
  expect(name, a, {n}, dims({what}));
  return Eigen::Map<const Vec>(a.data(), n);
}

Eigen::Vector3d vec3_arg(const char* name, const In& a) {
  expect(name, a, {3}, "(3,)");
  return Eigen::Map<const Eigen::Vector3d>(a.data());
}

/// (n, width) rows: n = -1 takes any number of rows; `rows` and `cols` name them in the message.
void expect_rows(const char* name, const In& a, long n, long width, const std::string& rows, const std::string& cols) {
  expect(name, a, {n, width}, dims({n < 0 ? rows : rows + " = " + std::to_string(n), cols}));
}

std::string nq_text(long nq) { return "nq = " + std::to_string(nq); }

/// locked and free together name every coordinate 0..nq-1 once.
void check_split(const std::array<int, 3>& locked, const std::array<int, 12>& free, int nq) {
  std::vector<int> seen(nq, 0);
  for (int i : locked)
    if (i < 0 || i >= nq || seen[i]++) throw ArgumentError("locked indices must be 3 distinct indices in 0..nq-1");
  for (int i : free)
    if (i < 0 || i >= nq || seen[i]++)
      throw ArgumentError("free indices must be the 12 indices in 0..nq-1 that are not locked, each once");
}

SE3 to_se3(const Eigen::Matrix4d& h) { return SE3(h.topLeftCorner<3, 3>(), h.topRightCorner<3, 1>()); }

const char* const STATUS_NAMES[] = {"ok", "no_convergence", "unreachable", "branch_jump"};

nb::tuple frame_tuple(const FrameResult& r) {
  return nb::make_tuple(r.q, r.residual, r.iterations, STATUS_NAMES[r.status], r.cond);
}

/// f() on the solver with the GIL released and the solver's lock held (never wait for the lock holding the GIL).
template <typename F>
auto exclusive(Displacement& d, F&& f) {
  nb::gil_scoped_release release;
  std::lock_guard<std::mutex> lock(d.mutex());
  return f();
}

PyObject* shape_error = nullptr;
PyObject* parameter_error = nullptr;

/// The kernel's exceptions, and any other std::exception (e.g. Pinocchio's), as limbmodel's LimbModelError.
void translate(const std::exception_ptr& p, void*) {
  try {
    std::rethrow_exception(p);
  } catch (const ShapeError& e) {
    PyErr_SetString(shape_error, e.what());
  } catch (const ArgumentError& e) {
    PyErr_SetString(parameter_error, e.what());
  } catch (const nb::python_error&) {
    throw;
  } catch (const nb::builtin_exception&) {
    throw;
  } catch (const std::bad_alloc&) {
    throw;
  } catch (const std::exception& e) {
    PyErr_SetString(parameter_error, (std::string("the compiled kernel refused the call: ") + e.what()).c_str());
  }
}

}  // namespace

NB_MODULE(_kernel, m) {
  m.doc() =
      "limbmodel's compiled per-frame solvers (displacement, cut-tree statics, rates).\n"
      "Every loop over frames runs with the GIL released; a Limb may be used by several threads at once\n"
      "(each call has a workspace of its own), a Displacement by one thread at a time (calls wait their turn).";
  m.attr("PINOCCHIO_VERSION") = PINOCCHIO_VERSION;
  m.attr("STATUS_NAMES") = nb::make_tuple("ok", "no_convergence", "unreachable", "branch_jump");
  nb::module_ errors = nb::module_::import_("limbmodel.errors");
  m.attr("ShapeError") = errors.attr("ShapeError");
  m.attr("InvalidParameterError") = errors.attr("InvalidParameterError");
  shape_error = m.attr("ShapeError").ptr();  // kept alive by the module's attributes
  parameter_error = m.attr("InvalidParameterError").ptr();
  nb::register_exception_translator(translate);

  nb::class_<Limb>(m, "Limb", "The open tree from URDF text, with gravity (m/s²) and two loop cuts.")
      .def(
          "__init__",
          [](Limb* self, const std::string& urdf_text, In gravity,
             const std::vector<std::tuple<size_t, In, size_t, In>>& cuts) {
            const Vec3 g = vec3_arg("gravity", gravity);
            std::vector<Cut> c;
            for (const auto& [j1, m1, j2, m2] : cuts) {
              expect("cut placement", m1, {4, 4}, "(4, 4)");
              expect("cut placement", m2, {4, 4}, "(4, 4)");
              c.push_back({j1, to_se3(Eigen::Map<const RowMat4>(m1.data())), j2,
                           to_se3(Eigen::Map<const RowMat4>(m2.data()))});
            }
            new (self) Limb(urdf_text, g, c);
          },
          "urdf_text"_a, "gravity"_a, "cuts"_a,
          "cuts: (joint1 id, placement1 4×4, joint2 id, placement2 4×4) of each loop, c1 then c2.")
      .def("copy", [](const Limb& self) { return new Limb(self); },
           "Another limb on the same model and cuts, whose cuts can be moved independently.")
      .def_prop_ro("nq", &Limb::nq)
      .def_prop_ro("njoints", &Limb::njoints)
      .def(
          "set_cut_placement1",
          [](Limb& self, int k, In h) {
            expect("placement", h, {4, 4}, "(4, 4)");
            self.set_cut_placement1(k, to_se3(Eigen::Map<const RowMat4>(h.data())));
          },
          "k"_a, "placement"_a,
          "Move cut k's frame c1 (4×4 in its joint's frame, m). Calls already running keep the old cut.")
      .def(
          "closure_residual",
          [](const Limb& self, In q) -> Vec12 {
            auto ws = self.lease();
            return ws->evaluate(vector_arg("q", q, ws->nq(), nq_text(ws->nq())));
          },
          "q"_a, "The 12 closure residuals at q: loop 1 then loop 2, each (linear m, angular rad).")
      .def(
          "closure_jacobian",
          [](const Limb& self, In q) -> Eigen::MatrixXd {
            auto ws = self.lease();
            return ws->evaluate_with_jacobian(vector_arg("q", q, ws->nq(), nq_text(ws->nq())));
          },
          "q"_a, "Exact Jacobian (12, nq) of closure_residual at q.")
      .def(
          "closure_terms",
          [](const Limb& self, In q) {
            auto ws = self.lease();
            const Eigen::MatrixXd jacobian = ws->evaluate_with_jacobian(vector_arg("q", q, ws->nq(), nq_text(ws->nq())));
            return nb::make_tuple(Vec12(ws->residual), jacobian, Eigen::MatrixXd(ws->twist));
          },
          "q"_a, "(closure_residual, closure_jacobian, twist_jacobian) at q from one Pinocchio pass.")
      .def(
          "twist_jacobian",
          [](const Limb& self, In q) -> Eigen::MatrixXd {
            auto ws = self.lease();
            return ws->twist_jacobian(vector_arg("q", q, ws->nq(), nq_text(ws->nq())));
          },
          "q"_a,
          "Relative-twist Jacobian (12, nq) of both cuts at q (frame 2's twist relative to frame 1, in frame 1).");

  nb::class_<Displacement>(m, "Displacement", "Newton and branch-tracking continuation of the closure.")
      .def(
          "__init__",
          [](Displacement* self, const Limb& limb, const std::array<int, 3>& locked, const std::array<int, 12>& free,
             In q_scale, const std::vector<int>& free_angles, In jacobian_scale,
             std::optional<std::array<int, 2>> wrist_xy, double reach_m, double r1z_m, double tolerance,
             int max_iterations, int max_backtracks, double max_input_step, double min_input_step,
             double max_input_path, double max_deviation_ratio, double deviation_floor, int max_substeps) {
            const int nq = limb.nq();
            check_split(locked, free, nq);
            for (int i : free_angles)
              if (std::find(free.begin(), free.end(), i) == free.end())
                throw ArgumentError("free_angles must be indices of free coordinates");
            if (wrist_xy)
              for (int i : *wrist_xy)
                if (i < 0 || i > 2) throw ArgumentError("wrist_xy must be positions 0..2 among the locked");
            expect("jacobian_scale", jacobian_scale, {12, 12}, "(12, 12)");
            if (!(tolerance > 0 && max_iterations >= 1 && max_backtracks >= 0 && max_substeps >= 1 &&
                  std::isfinite(reach_m) && std::isfinite(r1z_m)))
              throw ArgumentError("invalid solver settings (see SolverSettings)");
            Layout lay{locked, free, vector_arg("q_scale", q_scale, nq, nq_text(nq)), free_angles,
                       Mat12(Eigen::Map<const RowMat12>(jacobian_scale.data())), wrist_xy, reach_m, r1z_m};
            Settings s{tolerance,      max_iterations,      max_backtracks,  max_input_step, min_input_step,
                       max_input_path, max_deviation_ratio, deviation_floor, max_substeps};
            new (self) Displacement(limb, lay, s);
          },
          "limb"_a, "locked"_a, "free"_a, "q_scale"_a, "free_angles"_a, "jacobian_scale"_a, "wrist_xy"_a.none(),
          "reach_m"_a, "r1z_m"_a, "tolerance"_a, "max_iterations"_a, "max_backtracks"_a, "max_input_step"_a,
          "min_input_step"_a, "max_input_path"_a, "max_deviation_ratio"_a, "deviation_floor"_a, "max_substeps"_a,
          "A solver on the limb's current model and cuts, with a workspace of its own.")
      .def(
          "solve",
          [](Displacement& self, In q_guess, In values) {
            const Vec q = vector_arg("q_guess", q_guess, self.nq(), nq_text(self.nq()));
            const Eigen::Vector3d v = vec3_arg("values", values);
            return frame_tuple(exclusive(self, [&] { return self.solve_afresh(q, v); }));
          },
          "q_guess"_a, "values"_a, "Newton alone: (q, residual, iterations, status, cond=nan).")
      .def(
          "reset",
          [](Displacement& self, In q0) {
            const Vec q = vector_arg("q0", q0, self.nq(), nq_text(self.nq()));
            exclusive(self, [&] { self.reset(q); });
          },
          "q0"_a, "Forget the anchor; the next frame is solved from q0.")
      .def(
          "start_at",
          [](Displacement& self, In q_guess, In values) {
            const Vec q = vector_arg("q_guess", q_guess, self.nq(), nq_text(self.nq()));
            const Eigen::Vector3d v = vec3_arg("values", values);
            return exclusive(self, [&] { return self.start_at(q, v); });
          },
          "q_guess"_a, "values"_a, "Make the closed posture near q_guess at values the anchor; False if it fails.")
      .def(
          "reachable", [](const Displacement& self, In values) { return self.reachable(vec3_arg("values", values)); },
          "values"_a, "False only when r1x and r1y are locked and put the wrist beyond humerus + radius.")
      .def(
          "step",
          [](Displacement& self, In values) {
            const Eigen::Vector3d v = vec3_arg("values", values);
            return frame_tuple(exclusive(self, [&] { return self.step(v); }));
          },
          "values"_a, "The next frame, continued from the anchor: (q, residual, iterations, status, cond).")
      .def(
          "run",
          [](Displacement& self, In values, std::optional<nb::callable> progress, long progress_every) {
            expect_rows("values", values, -1, 3, "N", "3");
            if (progress_every < 1)
              throw ArgumentError("progress_every must be a number of frames >= 1, got " +
                                  std::to_string(progress_every));
            const size_t n = values.shape(0);
            const int nq = self.nq();
            auto q = new_array<double>({n, static_cast<size_t>(nq)}, NaN);
            auto residual = new_array<double>({n}, NaN);
            auto cond = new_array<double>({n}, NaN);
            auto status = new_array<int8_t>({n}, 0);
            auto iterations = new_array<int64_t>({n}, 0);
            double *q_out = q.data(), *residual_out = residual.data(), *cond_out = cond.data();
            int8_t* status_out = status.data();
            int64_t* iterations_out = iterations.data();
            const double* v = values.data();
            exclusive(self, [&] {
              for (size_t k = 0; k < n; ++k) {
                const FrameResult r = self.step(Eigen::Map<const Eigen::Vector3d>(v + 3 * k));
                residual_out[k] = r.residual;
                status_out[k] = static_cast<int8_t>(r.status);
                iterations_out[k] = r.iterations;
                if (r.status == OK) {
                  std::copy(r.q.data(), r.q.data() + nq, q_out + k * nq);
                  cond_out[k] = r.cond;
                }
                if (progress && ((k + 1) % static_cast<size_t>(progress_every) == 0 || k + 1 == n)) {
                  nb::gil_scoped_acquire acquire;
                  (*progress)(k + 1, n);
                }
              }
            });
            return nb::make_tuple(q, residual, status, iterations, cond);
          },
          "values"_a, "progress"_a.none() = nb::none(), "progress_every"_a = 256,
          "Every frame of values (N, 3) by step(): (q (N, nq), residual, status codes (index into STATUS_NAMES),\n"
          "iterations, cond). progress(done, N) is called every progress_every frames and at the end; the frames\n"
          "are solved with the GIL released.")
      .def(
          "conditioning",
          [](const Displacement& self, In jf) {
            expect("jf", jf, {12, 12}, "(12, 12)");
            return self.conditioning(Mat12(Eigen::Map<const RowMat12>(jf.data())));
          },
          "jf"_a)
      .def(
          "closed_jacobian",
          [](Displacement& self, In q) {
            const Vec qv = vector_arg("q", q, self.nq(), nq_text(self.nq()));
            Mat12 jf;
            Eigen::Matrix<double, 12, 3> jl;
            exclusive(self, [&] { self.closed_jacobian(qv, jf, jl); });
            return nb::make_tuple(jf, jl);
          },
          "q"_a, "(free (12, 12), locked (12, 3)) columns of the relative-twist Jacobian at a closed q.");

  m.def(
      "open_tree",
      [](const Limb& limb, size_t radius_joint, In r7_BE, const std::vector<size_t>& wrench_joints,
         const std::vector<size_t>& placement_joints, In q, In Fd_N, In Td7_Nm, std::optional<In> v,
         std::optional<In> a, std::optional<InMask> evaluate, bool with_jacobian) {
        auto ws = limb.lease();
        const long nq = ws->nq(), nv = ws->model().nv, njoints = ws->model().njoints;
        expect_rows("q", q, -1, nq, "N", nq_text(nq));
        const long n = static_cast<long>(q.shape(0));
        expect_rows("Fd_N", Fd_N, n, 3, "N", "3");
        expect_rows("Td7_Nm", Td7_Nm, n, 3, "N", "3");
        if (v) expect_rows("velocities", *v, n, nv, "N", "nv = " + std::to_string(nv));
        if (a) expect_rows("accelerations", *a, n, nv, "N", "nv = " + std::to_string(nv));
        if (evaluate) expect("frames", *evaluate, {n}, dims({"N = " + std::to_string(n)}));
        const Vec3 r7 = vec3_arg("r7_BE", r7_BE);
        for (size_t j : wrench_joints)
          if (j >= static_cast<size_t>(njoints)) throw ArgumentError("wrench joint out of range");
        for (size_t j : placement_joints)
          if (j >= static_cast<size_t>(njoints)) throw ArgumentError("placement joint out of range");
        if (radius_joint >= static_cast<size_t>(njoints)) throw ArgumentError("radius joint out of range");
        OpenTreeLayout lay{radius_joint, r7, {wrench_joints.begin(), wrench_joints.end()},
                           {placement_joints.begin(), placement_joints.end()}};
        const size_t un = static_cast<size_t>(n), unv = static_cast<size_t>(nv);
        auto torque = new_array<double>({un, unv}, NaN);
        auto local = new_array<double>({un, wrench_joints.size(), 6}, NaN);
        auto placements = new_array<double>({un, placement_joints.size(), 4, 4}, NaN);
        std::optional<Array<double>> jacobian;
        if (with_jacobian) jacobian = new_array<double>({un, 12, unv}, NaN);
        OpenTreeOutput out{torque.data(), local.data(), placements.data(), with_jacobian ? jacobian->data() : nullptr};
        const double *qd = q.data(), *fd = Fd_N.data(), *td = Td7_Nm.data();
        const double *vd = v ? v->data() : nullptr, *ad = a ? a->data() : nullptr;
        const bool* ed = evaluate ? evaluate->data() : nullptr;
        {
          nb::gil_scoped_release release;
          open_tree(*ws, lay, n, qd, fd, td, vd, ad, ed, out);
        }
        return nb::make_tuple(torque, local, placements, jacobian);
      },
      "limb"_a, "radius_joint"_a, "r7_BE"_a, "wrench_joints"_a, "placement_joints"_a, "q"_a, "Fd_N"_a, "Td7_Nm"_a,
      "velocities"_a.none(), "accelerations"_a.none(), "frames"_a.none(), "with_jacobian"_a,
      "The cut tree of n frames: (torque (n, nv), data.f of wrench_joints (n, nw, 6), placements of\n"
      "placement_joints (n, np, 4, 4), relative-twist Jacobian (n, 12, nv) or None); NaN where frames is False.\n"
      "Runs with the GIL released.");

  m.def(
      "loop_wrenches",
      [](In jacobian, In torque, std::optional<In> generalized_force, const std::array<int, 12>& free,
         const std::array<int, 3>& actuated, In scale) {
        expect("jacobian", jacobian, {-1, 12, -1}, "(N, 12, nv)");
        const long n = static_cast<long>(jacobian.shape(0)), nv = static_cast<long>(jacobian.shape(2));
        expect_rows("torque", torque, n, nv, "N", "nv = " + std::to_string(nv));
        if (generalized_force)
          expect_rows("generalized_forces", *generalized_force, n, nv, "N", "nv = " + std::to_string(nv));
        expect("scale", scale, {12, 12}, "(12, 12)");
        for (int i : free)
          if (i < 0 || i >= nv) throw ArgumentError("free index out of range");
        for (int i : actuated)
          if (i < 0 || i >= nv) throw ArgumentError("actuated index out of range");
        const Mat12 sc(Eigen::Map<const RowMat12>(scale.data()));
        const size_t un = static_cast<size_t>(n);
        auto efforts = new_array<double>({un, 3}, NaN);
        auto lam = new_array<double>({un, 12}, NaN);
        auto cond = new_array<double>({un}, NaN);
        auto cond_si = new_array<double>({un}, NaN);
        const double *jd = jacobian.data(), *td = torque.data(), *gd = generalized_force ? generalized_force->data() : nullptr;
        double *ed = efforts.data(), *ld = lam.data(), *cd = cond.data(), *sd = cond_si.data();
        {
          nb::gil_scoped_release release;
          loop_wrenches(n, static_cast<int>(nv), jd, td, gd, free, actuated, sc, ed, ld, cd, sd);
        }
        return nb::make_tuple(efforts, lam, cond, cond_si);
      },
      "jacobian"_a, "torque"_a, "generalized_forces"_a.none(), "free"_a, "actuated"_a, "scale"_a,
      "Three-actuator loop wrenches of n frames: (efforts (n, 3), lambda (n, 12), cond (n), cond_si (n)) from the\n"
      "cut tree's relative-twist Jacobian (n, 12, nv) and torque (n, nv); NaN where not finite, inf cond if singular.\n"
      "Runs with the GIL released.");

  m.def(
      "closed_loop_rates",
      [](const Limb& limb, const std::array<int, 3>& locked, const std::array<int, 12>& free, In q, In locked_velocity,
         In locked_acceleration) {
        auto ws = limb.lease();
        const long nq = ws->nq(), nv = ws->model().nv;
        expect_rows("q", q, -1, nq, "N", nq_text(nq));
        const long n = static_cast<long>(q.shape(0));
        expect_rows("locked_velocity", locked_velocity, n, 3, "N", "3");
        expect_rows("locked_acceleration", locked_acceleration, n, 3, "N", "3");
        check_split(locked, free, static_cast<int>(nq));
        const size_t un = static_cast<size_t>(n), unv = static_cast<size_t>(nv);
        auto velocity = new_array<double>({un, unv}, NaN);
        auto acceleration = new_array<double>({un, unv}, NaN);
        auto velocity_residual = new_array<double>({un}, NaN);
        auto acceleration_residual = new_array<double>({un}, NaN);
        const double *qd = q.data(), *lv = locked_velocity.data(), *la = locked_acceleration.data();
        double *vo = velocity.data(), *ao = acceleration.data(), *vr = velocity_residual.data(),
               *ar = acceleration_residual.data();
        {
          nb::gil_scoped_release release;
          closed_loop_rates(*ws, locked, free, n, qd, lv, la, vo, ao, vr, ar);
        }
        return nb::make_tuple(velocity, acceleration, velocity_residual, acceleration_residual);
      },
      "limb"_a, "locked"_a, "free"_a, "q"_a, "locked_velocity"_a, "locked_acceleration"_a,
      "Closed-loop q̇, q̈ (n, nv) and the max-abs velocity and acceleration residuals (n) of both loops.\n"
      "Runs with the GIL released.");
}

// Timings from C++ (no Python in the loop) of the step, its Jacobian and the bare Pinocchio kernels they call,
// for `rs-ocp benchmark` (src/rs_ocp/bench.py): ratios measured side by side in one run.
#include "step.hpp"
#include "algorithms.hpp"

#include <chrono>
#include <limits>


namespace rs_ocp {

namespace pin = pinocchio;

namespace {
template <typename F>
double best_time(F&& f, int number, int rounds) {
  double best = std::numeric_limits<double>::infinity();
  for (int r = 0; r < rounds; ++r) {
    const auto start = std::chrono::steady_clock::now();
    for (int i = 0; i < number; ++i) f();
    const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    best = std::min(best, s / number);
  }
  return best;
}
}  // namespace

// Pinocchio's kernels of one node's step for the M samples us (M, nu) whose next velocities are v_next: a
// configuration (CRBA, non-linear effects, the constraints' Jacobian and gaps), then per sample PGS (for as
// many iterations as the step ran it, pgs_iterations: the verified early stop's) and the integration. Out of
// line, as the next, so that a profiler can count them (examples/instruction_counts.py)
[[gnu::noinline]] void Step::bare_step_kernels(const Configuration& cfg, const VectorXd& x,
                                               const Eigen::Ref<const RowMatrixXd>& us,
                                               const std::vector<VectorXd>& v_next,
                                               const std::vector<int>& pgs_iterations) {
  const int nq = model_.nq, nv = model_.nv;
  const VectorXd q = x.head(nq), v = x.tail(nv);
  MatrixXd J;
  VectorXd gap, lam;
  int iterations = 0;
  if (nc_) {   // the constraint kernels: the same calls as the step's (kernels.cpp)
    algorithms::crba_world(model_, data_, q);
    algorithms::non_linear_effects(model_, data_, q, v);
    constraints_at(q, J, gap);
  }
  for (Index i = 0; i < us.rows(); ++i) {
    const VectorXd u = us.row(i).transpose();
    if (nc_ == 0) {
      algorithms::aba(model_, data_, q, v, B_ * u);
    } else {
      const VectorXd g = cfg.J * (v + dt_ * cfg.minv * (B_ * u - cfg.nle)) + cfg.b;
      pgs(cfg.G_solver, g, zero_impulses_, pgs_iterations[i], lam, iterations);
    }
    algorithms::integrate(model_, q, dt_ * v_next[i]);
  }
}

// ... and the kernels of their Jacobians: per sample ABA's derivatives, the joint Jacobians and kinematics
// derivatives where rows move with q, dIntegrate
[[gnu::noinline]] void Step::bare_jacobian_kernels(const VectorXd& x, const Eigen::Ref<const RowMatrixXd>& us,
                                                   const std::vector<VectorXd>& v_next) {
  const int nq = model_.nq, nv = model_.nv;
  const VectorXd q = x.head(nq), v = x.tail(nv), zero = VectorXd::Zero(nv);
  algorithms::Forces fext(model_.njoints, pin::Force::Zero());
  MatrixXd jq = MatrixXd::Zero(nv, nv), jv = MatrixXd::Zero(nv, nv);
  for (Index i = 0; i < us.rows(); ++i) {
    algorithms::aba_derivatives(model_, data_, q, v, B_ * us.row(i).transpose(), fext);
    if (kinematic_rows_) {
      algorithms::joint_jacobians(model_, data_, q);
      algorithms::forward_kinematics_derivatives(model_, data_, q, v_next[i], zero);
    }
    algorithms::d_integrate(model_, q, dt_ * v_next[i], jq, pin::ARG0);
    algorithms::d_integrate(model_, q, dt_ * v_next[i], jv, pin::ARG1);
  }
}

StepTimings Step::time_step(const VectorXd& x, const Eigen::Ref<const RowMatrixXd>& us, int number, int rounds) {
  StepTimings out;
  const Index M = us.rows();
  Configuration cfg;
  Solution sol;
  Derivatives der;
  // ours: one configuration per node, then M samples (step; step + Jacobian)
  out.step = best_time([&] {
    configure(x, cfg);
    for (Index i = 0; i < M; ++i) solve(cfg, us.row(i).transpose(), sol);
  }, number, rounds) / M;
  out.step_and_jacobian = best_time([&] {
    configure(x, cfg);
    for (Index i = 0; i < M; ++i) {
      const VectorXd u = us.row(i).transpose();
      solve(cfg, u, sol);
      derivatives(cfg, u, sol, der);
    }
  }, number, rounds) / M;
  // the bare kernels: what any implementation of this step must call, with the same sharing per node
  configure(x, cfg);
  std::vector<VectorXd> v_next(M);
  std::vector<int> iterations(M);
  for (Index i = 0; i < M; ++i) {
    solve(cfg, us.row(i).transpose(), sol);
    v_next[i] = sol.v_next;
    iterations[i] = std::max(sol.iterations, 1);
  }
  out.kernels_step = best_time([&] { bare_step_kernels(cfg, x, us, v_next, iterations); }, number, rounds) / M;
  out.kernels_step_and_jacobian = best_time([&] {
    bare_step_kernels(cfg, x, us, v_next, iterations);
    bare_jacobian_kernels(x, us, v_next);
  }, number, rounds) / M;
  return out;
}

}  // namespace rs_ocp

// Timings from C++ (no Python in the loop) of the step, its Jacobian and the bare Pinocchio kernels they call,
// for `rs-ocp benchmark` (src/rs_ocp/bench.py): ratios measured side by side in one run.
#include "step.hpp"

#include <chrono>
#include <limits>

#include <pinocchio/algorithm/aba.hpp>
#include <pinocchio/algorithm/aba-derivatives.hpp>
#include <pinocchio/algorithm/crba.hpp>
#include <pinocchio/algorithm/rnea.hpp>
#include <pinocchio/algorithm/jacobian.hpp>
#include <pinocchio/algorithm/kinematics.hpp>
#include <pinocchio/algorithm/kinematics-derivatives.hpp>
#include <pinocchio/algorithm/joint-configuration.hpp>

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
  const int nq = model_.nq, nv = model_.nv;
  const VectorXd q = x.head(nq), v = x.tail(nv);
  configure(x, cfg);
  std::vector<VectorXd> v_next(M);
  for (Index i = 0; i < M; ++i) {
    solve(cfg, us.row(i).transpose(), sol);
    v_next[i] = sol.v_next;
  }
  const VectorXd zero = VectorXd::Zero(nv), no_guess = VectorXd::Zero(nc_);
  pin::container::aligned_vector<pin::Force> fext(model_.njoints, pin::Force::Zero());
  MatrixXd J;
  VectorXd gap, lam;
  int iterations = 0;
  auto kernels_configuration = [&] {   // the constraint kernels: the same calls as the step's (kernels.cpp)
    if (nc_ == 0) return;
    pin::crba(model_, data_, q, pin::Convention::WORLD);
    pin::nonLinearEffects(model_, data_, q, v);
    constraints_at(q, J, gap);
  };
  auto kernels_sample = [&](Index i) {
    const VectorXd u = us.row(i).transpose();
    if (nc_ == 0) {
      pin::aba(model_, data_, q, v, (B_ * u).eval());
    } else {
      const VectorXd g = cfg.J * (v + dt_ * cfg.minv * (B_ * u - cfg.nle)) + cfg.b;
      pgs(cfg.G_solver, g, no_guess, lam, iterations);
    }
    pin::integrate(model_, q, (dt_ * v_next[i]).eval());
  };
  out.kernels_step = best_time([&] {
    kernels_configuration();
    for (Index i = 0; i < M; ++i) kernels_sample(i);
  }, number, rounds) / M;
  MatrixXd jq = MatrixXd::Zero(nv, nv), jv = MatrixXd::Zero(nv, nv);
  out.kernels_step_and_jacobian = best_time([&] {
    kernels_configuration();
    for (Index i = 0; i < M; ++i) {
      kernels_sample(i);
      pin::computeABADerivatives(model_, data_, q, v, (B_ * us.row(i).transpose()).eval(), fext);
      if (has_contacts_) {
        pin::computeJointJacobians(model_, data_, q);
        pin::computeForwardKinematicsDerivatives(model_, data_, q, v_next[i], zero);
      }
      pin::dIntegrate(model_, q, (dt_ * v_next[i]).eval(), jq, pin::ARG0);
      pin::dIntegrate(model_, q, (dt_ * v_next[i]).eval(), jv, pin::ARG1);
    }
  }, number, rounds) / M;
  return out;
}

}  // namespace rs_ocp

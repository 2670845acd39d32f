// The smoothed dynamics' sample loop in compiled code (reference: src/rs_ocp/smoothing.py, SmoothedDynamics):
// at each node, M perturbed controls u + eps z_i share one configuration; the estimate is the (tangent-space)
// mean of the next states, the mean of the sample Jacobians (first order) or the variance-reduced
// (f(x, u + eps z_i) - f(x, u)) z_i^T / eps (zero order), and their standard errors.
#pragma once

#include "step.hpp"

namespace rs_ocp {

struct SmoothingOptions {
  double eps = 0.0;
  bool zero_order = false;
  bool derivatives = true;
  bool stderr_ = false;
};

// Estimates at K nodes, row-major stacks: x_next (K, nx), fx (K * ndx, ndx), fu (K * ndx, nu),
// x_stderr (K, ndx), fu_stderr (K * ndx, nu)
struct Estimates {
  RowMatrixXd x_next, fx, fu, x_stderr, fu_stderr;
  void resize(Index nodes, Index nx, Index ndx, Index nu, const SmoothingOptions& opt);
};

class Smoother {
 public:
  explicit Smoother(Step& step) : step_(step) {}
  // one node, samples Z (M, nu): writes row `node` of the estimates
  void node(const VectorXd& x, const VectorXd& u, const Eigen::Ref<const RowMatrixXd>& Z,
            const SmoothingOptions& opt, Estimates& out, Index node);
  // the smoothed next state alone (the line search's rollouts)
  VectorXd next_state(const VectorXd& x, const VectorXd& u, const Eigen::Ref<const RowMatrixXd>& Z, double eps);
  // all N nodes from given states xs (N, nx), controls us (N, nu), samples Z (N * M, nu)
  void evaluate(const Eigen::Ref<const RowMatrixXd>& xs, const Eigen::Ref<const RowMatrixXd>& us,
                const Eigen::Ref<const RowMatrixXd>& Z, Index samples, const SmoothingOptions& opt,
                Estimates& out);
  // a rollout from x0: states (N + 1, nx), NaN after the first non-finite one
  RowMatrixXd rollout(const VectorXd& x0, const Eigen::Ref<const RowMatrixXd>& us,
                      const Eigen::Ref<const RowMatrixXd>& Z, Index samples, const SmoothingOptions& opt,
                      Estimates& out);

 private:
  VectorXd mean(const std::vector<VectorXd>& xs) const;
  Step& step_;
  Configuration cfg_;
  Solution sol_;
  Derivatives der_;
};

}  // namespace rs_ocp

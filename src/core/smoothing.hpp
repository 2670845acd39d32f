// The smoothed dynamics' sample loop in compiled code (reference: src/rs_ocp/smoothing.py, SmoothedDynamics):
// at each node, M perturbed controls u + eps z_i share one configuration; the estimate is the (tangent-space)
// mean of the next states, the mean of the sample Jacobians (first order) or the variance-reduced
// (f(x, u + eps z_i) - f(x, u)) z_i^T / eps (zero order), and their standard errors.
// With threads > 1 the samples of a node (M >= 2) are shared out over a thread pool, each thread taking the next
// sample not taken, with its own copy of the Step configured at the node's state (so no scratch is shared); a
// sample's outcome does not depend on the thread, and the sums run over the samples in their order afterwards,
// so the estimates are bit-identical for any thread count.
#pragma once

#include <memory>

#include "pool.hpp"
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
  explicit Smoother(Step& step) : step_(step), lanes_(1) { lanes_[0].step = &step_; }
  // the threads of the sample loop (1: this thread alone); copies the Step as it is now, so call it again after
  // the Step changes (pieces added, solver settings)
  void set_threads(int threads);
  int threads() const { return pool_ ? pool_->size() : 1; }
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
  // solve (and differentiate) the M samples u + eps Z_i at x: next states into xs_, Jacobians into fxs_, fus_
  void solve_samples(const VectorXd& x, const VectorXd& u, const Eigen::Ref<const RowMatrixXd>& Z, double eps,
                     bool derivatives);
  // sample i (u + eps Z_i) on `step` at its configuration `cfg`: into xs_[i] (and fxs_[i], fus_[i])
  void sample(Step& step, Configuration& cfg, Solution& sol, Derivatives& der, const VectorXd& u,
              const Eigen::Ref<const RowMatrixXd>& Z, double eps, bool derivatives, Index i);
  struct Lane {   // what one thread of the sample loop works with
    Step* step;
    Configuration cfg;
    Solution sol;
    Derivatives der;
  };
  Step& step_;
  std::vector<Step> copies_;        // the Steps of threads 1 .. threads-1
  std::vector<Lane> lanes_;         // one per thread; lane 0, the calling thread's, runs on step_
  std::unique_ptr<ThreadPool> pool_;
  std::vector<VectorXd> xs_;        // per sample
  std::vector<MatrixXd> fxs_, fus_;
};

}  // namespace rs_ocp

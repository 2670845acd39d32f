// The smoothed dynamics' sample loop in compiled code (reference: src/rs_ocp/smoothing.py, SmoothedDynamics):
// at each node, M perturbed controls u + eps z_i share one configuration; the estimate is the (tangent-space)
// mean of the next states, the mean of the sample Jacobians (first order) or the variance-reduced
// (f(x, u + eps z_i) - f(x, u)) z_i^T / eps (zero order), and their standard errors.
// With threads > 1, a rollout (whose nodes follow one another) shares the samples of each node (M >= 2) out over a
// thread pool, each thread taking the next sample not taken, with its own copy of the Step configured at the
// node's state (so no scratch is shared); `evaluate` at given states shares out whole nodes instead (no barrier
// per node, one configuration per node). A sample's outcome does not depend on the thread, and the sums run over
// a node's samples in their order afterwards, so the estimates are bit-identical for any thread count.
// A lane can trace a rollout of the true dynamics it steps on its own (classical DDP's line search: one
// noise-free sample a node, no derivatives): per node its state, control, configuration and solution; the
// Jacobians at the same state and control (the linearization along the trajectory the line search has just
// taken) then reuse that solve instead of solving the node's step again. Only where the step is a function of
// (x, u) (PGS from zero impulses), so what is reused is what solving again gives, bit for bit.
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
  // the contact solves of the Step and of its threads' copies, those of earlier copies included (only grows)
  ContactCounts contact_counts() const;
  // one node, samples Z (M, nu): writes row `node` of the estimates
  void node(const VectorXd& x, const VectorXd& u, const Eigen::Ref<const RowMatrixXd>& Z,
            const SmoothingOptions& opt, Estimates& out, Index node);
  // the smoothed next state alone (the line search's rollouts); with `beside`, also the noise-free step from
  // the state beside->x under u, one more task for the threads (the true rollout beside the smoothed one)
  struct Beside {
    VectorXd x, x_next;
  };
  VectorXd next_state(const VectorXd& x, const VectorXd& u, const Eigen::Ref<const RowMatrixXd>& Z, double eps,
                      Beside* beside = nullptr);
  // the smoothed next state computed on thread w's Step alone, its samples one after the other (the same
  // state as next_state); for work that shares out whole rollouts over the threads (on_threads)
  VectorXd next_state_on(int w, const VectorXd& x, const VectorXd& u, const Eigen::Ref<const RowMatrixXd>& Z,
                         double eps);
  // task(w) for w = 0 .. threads() - 1, each on its own thread (w = 0 on this one)
  void on_threads(const std::function<void(int)>& task);
  // lane w's trace: start_trace forgets its last rollout and records the nodes it steps from now on on the lane
  // itself (next_state_on, or next_state on one thread), until stop_trace or a node that is not the true
  // dynamics' (more samples, noise, derivatives); forget drops every lane's (after the Step changed)
  void start_trace(int w);
  void stop_trace(int w) { lanes_[w].trace.on = false; }
  void forget();
  // whether derivatives reuse the traced solves (default true; false: every node solved again, as before)
  bool reuse_traces = true;
  // all N nodes from given states xs (N, nx), controls us (N, nu), samples Z (N * M, nu); with threads, each
  // thread takes the next node not taken
  void evaluate(const Eigen::Ref<const RowMatrixXd>& xs, const Eigen::Ref<const RowMatrixXd>& us,
                const Eigen::Ref<const RowMatrixXd>& Z, Index samples, const SmoothingOptions& opt,
                Estimates& out);
  // a rollout from x0: states (N + 1, nx), NaN after the first non-finite one
  RowMatrixXd rollout(const VectorXd& x0, const Eigen::Ref<const RowMatrixXd>& us,
                      const Eigen::Ref<const RowMatrixXd>& Z, Index samples, const SmoothingOptions& opt,
                      Estimates& out);

 private:
  struct Samples {   // a node's per-sample outcomes
    std::vector<VectorXd> xs;       // next states
    std::vector<MatrixXd> fxs, fus;  // Jacobians
    void resize(Index M, bool derivatives);
  };
  struct Traced {   // one node of a traced rollout: its state, its one sample's control u + eps Z_0, the solve
    VectorXd x, u;
    Configuration cfg;
    Solution sol;
  };
  struct Trace {
    std::vector<Traced> nodes;   // the first `length` are the rollout's nodes 0 .. length-1
    Index length = 0;
    bool on = false;
  };
  struct Lane {   // what one thread of the sample loop works with
    Step* step;
    Configuration cfg;
    Solution sol;
    Derivatives der;
    Samples own;   // a whole node's samples, when `evaluate` gives this lane whole nodes
    Trace trace;
  };
  VectorXd mean(const std::vector<VectorXd>& xs) const;
  // solve (and differentiate) the M samples u + eps Z_i at x into samples_, shared out over the threads (and
  // the step `beside`, without derivatives)
  void solve_samples(const VectorXd& x, const VectorXd& u, const Eigen::Ref<const RowMatrixXd>& Z, double eps,
                     bool derivatives, Beside* beside = nullptr);
  // sample i (u + eps Z_i) on the lane's Step at its configuration: into out.xs[i] (and out.fxs[i], out.fus[i])
  static void sample(Lane& lane, const VectorXd& u, const Eigen::Ref<const RowMatrixXd>& Z, double eps,
                     bool derivatives, Index i, Samples& out);
  // the traced node `node` of some lane at state x with the one sample's control u + eps Z_0, if one was traced
  // (and reuse is on), else nullptr
  const Traced* traced(Index node, const VectorXd& x, const VectorXd& u, const Eigen::Ref<const RowMatrixXd>& Z,
                       double eps) const;
  // the sample's next state and Jacobians from a traced node's solve, on the lane's Step: into out
  static void from_trace(Lane& lane, const Traced& node, Samples& out);
  // the M samples at x on one lane, one after the other, its Step configured at x first: into out
  static void samples_on(Lane& lane, const VectorXd& x, const VectorXd& u, const Eigen::Ref<const RowMatrixXd>& Z,
                         double eps, bool derivatives, Samples& out);
  // one node on one lane, its samples one after the other (lane == nullptr: shared out, into samples_)
  void node_on(Lane* lane, const VectorXd& x, const VectorXd& u, const Eigen::Ref<const RowMatrixXd>& Z,
               const SmoothingOptions& opt, Estimates& out, Index node);
  Step& step_;
  std::vector<Step> copies_;        // the Steps of threads 1 .. threads-1
  ContactCounts retired_;           // what the copies replaced by set_threads had counted
  std::vector<Lane> lanes_;         // one per thread; lane 0, the calling thread's, runs on step_
  std::unique_ptr<ThreadPool> pool_;
  Samples samples_;                 // a node's samples when they are shared out over the threads
};

}  // namespace rs_ocp

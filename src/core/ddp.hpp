// DDP's inner loops in compiled code (reference: src/rs_ocp/solvers/ddp.py and box_qp.py): the trajectory's cost
// derivatives, the Gauss-Newton backward pass (box-QP feed-forward under control bounds, as Crocoddyl's
// BoxDDP) and the line-search rollout u = u_bar + a k + K (x (-) x_bar) on the smoothed dynamics.
#pragma once

#include "costs.hpp"
#include "smoothing.hpp"

namespace rs_ocp {

struct TrajectoryCosts {        // node-stacked, row-major: lx (N+1, ndx), lxx ((N+1) ndx, ndx), ...
  double cost = 0.0;
  RowMatrixXd lx, lu, lxx, luu, lux;
};

struct Policy {
  bool ok = false;
  RowMatrixXd k, K;             // (N, nu), (N * nu, ndx)
  double dv1 = 0.0, dv2 = 0.0, qu_inf = 0.0;
};

struct Bounds {
  bool active = false;
  VectorXd lower, upper;
};

// minimise 0.5 x^T H x + g^T x over lower <= x <= upper by projected Newton (Tassa et al. 2014): the minimiser x
// and which of its entries no bound holds
struct BoxQP {
  VectorXd x;
  std::vector<bool> free;
};
// the solver with its workspace, kept between the nodes of a backward pass (no allocation once sized)
class BoxQPSolver {
 public:
  const BoxQP& solve(const MatrixXd& H, const VectorXd& g, const VectorXd& lower, const VectorXd& upper);

 private:
  BoxQP out_;
  VectorXd grad_, gf_, df_, direction_, trial_, hy_;
  MatrixXd hf_;
  Eigen::PartialPivLU<MatrixXd> lu_;
  std::vector<Index> idx_;
};

TrajectoryCosts trajectory_costs(CostModel& running, CostModel& terminal, const Eigen::Ref<const RowMatrixXd>& xs,
                                 const Eigen::Ref<const RowMatrixXd>& us);

Policy backward(const Eigen::Ref<const RowMatrixXd>& fx, const Eigen::Ref<const RowMatrixXd>& fu,
                const TrajectoryCosts& c, double reg, const Eigen::Ref<const RowMatrixXd>& us, const Bounds& bounds);

// returns the cost (+inf when the rollout or the cost is not finite); xs (N+1, nx), us_new (N, nu), and the
// number of nodes stepped (N, or fewer when it stopped at a non-finite one). With xs_true, also the noise-free
// rollout of us_new (N+1, nx; NaN from its first non-finite state and after the nodes stepped), node by node
// beside the samples (Smoother::Beside): the true rollout the line search judges a step by, on the threads
double forward(Step& step, Smoother& smoother, CostModel& running, CostModel& terminal, const VectorXd& x0,
               const Eigen::Ref<const RowMatrixXd>& xs_ref, const Eigen::Ref<const RowMatrixXd>& us_ref,
               const Policy& policy, double alpha, const Eigen::Ref<const RowMatrixXd>& Z, Index samples,
               const SmoothingOptions& opt, const Bounds& bounds, RowMatrixXd& xs, RowMatrixXd& us_new,
               Index& stepped, RowMatrixXd* xs_true = nullptr);

// forward for each step length of `alphas` at once, one rollout per thread (the true dynamics' line search,
// whose nodes have one sample and nothing else to share out): the same xs, us_new, cost and stepped as forward
// for each, the rollouts on the threads and their costs after them, in forward's order, on this thread
struct ForwardRollout {
  RowMatrixXd xs, us;
  double cost = 0.0;
  Index stepped = 0;
};
std::vector<ForwardRollout> forward_steps(Smoother& smoother, CostModel& running, CostModel& terminal,
                                          const Step& step, const VectorXd& x0,
                                          const Eigen::Ref<const RowMatrixXd>& xs_ref,
                                          const Eigen::Ref<const RowMatrixXd>& us_ref, const Policy& policy,
                                          const std::vector<double>& alphas, const Eigen::Ref<const RowMatrixXd>& Z,
                                          Index samples, const SmoothingOptions& opt, const Bounds& bounds);

}  // namespace rs_ocp

#include "smoothing.hpp"

#include <atomic>
#include <cmath>
#include <limits>
#include <stdexcept>

namespace rs_ocp {

void Estimates::resize(Index nodes, Index nx, Index ndx, Index nu, const SmoothingOptions& opt) {
  x_next.resize(nodes, nx);
  if (opt.derivatives) {
    fx.resize(nodes * ndx, ndx);
    fu.resize(nodes * ndx, nu);
  }
  if (opt.stderr_) {
    x_stderr.resize(nodes, ndx);
    if (opt.derivatives) fu_stderr.resize(nodes * ndx, nu);
  }
}

void Smoother::set_threads(int threads) {
  if (threads < 1) throw std::invalid_argument("threads must be >= 1");
  pool_.reset();
  lanes_.clear();
  copies_.assign(threads - 1, step_);
  lanes_.resize(threads);
  lanes_[0].step = &step_;
  for (int w = 1; w < threads; ++w) lanes_[w].step = &copies_[w - 1];
  if (threads > 1) pool_ = std::make_unique<ThreadPool>(threads);
}

void Smoother::sample(Step& step, Configuration& cfg, Solution& sol, Derivatives& der, const VectorXd& u,
                      const Eigen::Ref<const RowMatrixXd>& Z, double eps, bool derivatives, Index i) {
  const VectorXd ui = u + eps * Z.row(i).transpose();
  step.solve(cfg, ui, sol);
  xs_[i] = sol.x_next;
  if (derivatives) {
    step.derivatives(cfg, ui, sol, der);
    fxs_[i] = der.fx;
    fus_[i] = der.fu;
  }
}

void Smoother::solve_samples(const VectorXd& x, const VectorXd& u, const Eigen::Ref<const RowMatrixXd>& Z,
                             double eps, bool derivatives) {
  const Index M = Z.rows();
  xs_.resize(M);
  if (derivatives) {
    fxs_.resize(M);
    fus_.resize(M);
  }
  if (!pool_ || M < 2) {
    Lane& lane = lanes_[0];
    step_.configure(x, lane.cfg);
    for (Index i = 0; i < M; ++i) sample(step_, lane.cfg, lane.sol, lane.der, u, Z, eps, derivatives, i);
    return;
  }
  // each lane takes the next sample not taken (a contact solve can take 100x another's time), configured at x
  // before its first; what a sample gives does not depend on the lane that computes it
  std::atomic<Index> next{0};
  const std::function<void(int)> task = [&](int w) {
    Lane& lane = lanes_[w];
    bool configured = false;
    for (Index i = next.fetch_add(1); i < M; i = next.fetch_add(1)) {
      if (!configured) {
        lane.step->configure(x, lane.cfg);
        configured = true;
      }
      sample(*lane.step, lane.cfg, lane.sol, lane.der, u, Z, eps, derivatives, i);
    }
  };
  pool_->run(task);
}

VectorXd Smoother::mean(const std::vector<VectorXd>& xs) const {
  VectorXd sum = VectorXd::Zero(xs[0].size());
  if (step_.nq() == step_.nv() || xs.size() == 1) {
    for (const auto& x : xs) sum += x;
    return sum / static_cast<double>(xs.size());
  }
  VectorXd dsum = VectorXd::Zero(2 * step_.nv());   // the tangent-space mean at the first sample
  for (const auto& x : xs) dsum += step_.difference(xs[0], x);
  return step_.integrate(xs[0], dsum / static_cast<double>(xs.size()));
}

void Smoother::node(const VectorXd& x, const VectorXd& u, const Eigen::Ref<const RowMatrixXd>& Z,
                    const SmoothingOptions& opt, Estimates& out, Index node) {
  const Index M = Z.rows(), ndx = 2 * step_.nv(), nu = step_.nu();
  const double nan = std::numeric_limits<double>::quiet_NaN();
  solve_samples(x, u, Z, opt.eps, opt.derivatives);
  const std::vector<VectorXd>& xs = xs_;
  std::vector<MatrixXd>& fus = fus_;
  MatrixXd fx_sum = MatrixXd::Zero(ndx, ndx);
  if (opt.derivatives)
    for (Index i = 0; i < M; ++i) fx_sum += fxs_[i];
  const VectorXd x_next = mean(xs);
  out.x_next.row(node) = x_next.transpose();
  if (opt.stderr_) {
    if (M < 2) {
      out.x_stderr.row(node).setConstant(nan);
    } else {
      std::vector<VectorXd> dev(M);
      VectorXd m = VectorXd::Zero(ndx), var = VectorXd::Zero(ndx);
      for (Index i = 0; i < M; ++i) m += (dev[i] = step_.difference(x_next, xs[i]));
      m /= static_cast<double>(M);
      for (Index i = 0; i < M; ++i) var += (dev[i] - m).cwiseAbs2();
      out.x_stderr.row(node) = (var / static_cast<double>(M - 1)).cwiseSqrt().transpose() / std::sqrt(double(M));
    }
  }
  if (!opt.derivatives) return;
  if (opt.zero_order) {   // (f(x, u + eps z_i) - f(x, u)) z_i^T / eps
    Lane& lane = lanes_[0];
    if (pool_ && M >= 2) step_.configure(x, lane.cfg);   // lane 0 may have taken no sample of this node
    step_.solve(lane.cfg, u, lane.sol);
    const VectorXd nominal = lane.sol.x_next;
    for (Index i = 0; i < M; ++i) fus[i] = step_.difference(nominal, xs[i]) * Z.row(i) / opt.eps;
  }
  MatrixXd fu_sum = MatrixXd::Zero(ndx, nu);
  for (Index i = 0; i < M; ++i) fu_sum += fus[i];
  out.fx.middleRows(node * ndx, ndx) = fx_sum / static_cast<double>(M);
  const MatrixXd fu_mean = fu_sum / static_cast<double>(M);
  out.fu.middleRows(node * ndx, ndx) = fu_mean;
  if (opt.stderr_) {
    if (M < 2) {
      out.fu_stderr.middleRows(node * ndx, ndx).setConstant(nan);
    } else {
      MatrixXd var = MatrixXd::Zero(ndx, nu);
      for (Index i = 0; i < M; ++i) var += (fus[i] - fu_mean).cwiseAbs2();
      out.fu_stderr.middleRows(node * ndx, ndx) =
          (var / static_cast<double>(M - 1)).cwiseSqrt() / std::sqrt(double(M));
    }
  }
}

VectorXd Smoother::next_state(const VectorXd& x, const VectorXd& u, const Eigen::Ref<const RowMatrixXd>& Z,
                              double eps) {
  solve_samples(x, u, Z, eps, false);
  return mean(xs_);
}

void Smoother::evaluate(const Eigen::Ref<const RowMatrixXd>& xs, const Eigen::Ref<const RowMatrixXd>& us,
                        const Eigen::Ref<const RowMatrixXd>& Z, Index samples, const SmoothingOptions& opt,
                        Estimates& out) {
  const Index N = us.rows();
  out.resize(N, xs.cols(), 2 * step_.nv(), step_.nu(), opt);
  for (Index t = 0; t < N; ++t)
    node(xs.row(t).transpose(), us.row(t).transpose(), Z.middleRows(t * samples, samples), opt, out, t);
}

RowMatrixXd Smoother::rollout(const VectorXd& x0, const Eigen::Ref<const RowMatrixXd>& us,
                              const Eigen::Ref<const RowMatrixXd>& Z, Index samples, const SmoothingOptions& opt,
                              Estimates& out) {
  const Index N = us.rows(), nx = x0.size();
  const double nan = std::numeric_limits<double>::quiet_NaN();
  out.resize(N, nx, 2 * step_.nv(), step_.nu(), opt);
  RowMatrixXd xs = RowMatrixXd::Constant(N + 1, nx, nan);
  xs.row(0) = x0.transpose();
  Index t = 0;
  for (; t < N; ++t) {
    node(xs.row(t).transpose(), us.row(t).transpose(), Z.middleRows(t * samples, samples), opt, out, t);
    if (!out.x_next.row(t).allFinite()) break;
    xs.row(t + 1) = out.x_next.row(t);
  }
  const Index ndx = 2 * step_.nv();
  for (Index s = t + 1; s < N; ++s) {   // nodes not reached
    out.x_next.row(s).setConstant(nan);
    if (opt.derivatives) {
      out.fx.middleRows(s * ndx, ndx).setConstant(nan);
      out.fu.middleRows(s * ndx, ndx).setConstant(nan);
    }
    if (opt.stderr_) {
      out.x_stderr.row(s).setConstant(nan);
      if (opt.derivatives) out.fu_stderr.middleRows(s * ndx, ndx).setConstant(nan);
    }
  }
  return xs;
}

}  // namespace rs_ocp

#include "smoothing.hpp"

#include <cmath>
#include <limits>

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
  step_.configure(x, cfg_);
  std::vector<VectorXd> xs(M);
  std::vector<MatrixXd> fus;
  MatrixXd fx_sum = MatrixXd::Zero(ndx, ndx);
  if (opt.derivatives) fus.resize(M);
  for (Index i = 0; i < M; ++i) {
    const VectorXd ui = u + opt.eps * Z.row(i).transpose();
    step_.solve(cfg_, ui, sol_);
    xs[i] = sol_.x_next;
    if (opt.derivatives) {
      step_.derivatives(cfg_, ui, sol_, der_);
      fx_sum += der_.fx;
      fus[i] = der_.fu;
    }
  }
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
    step_.solve(cfg_, u, sol_);
    const VectorXd nominal = sol_.x_next;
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
  step_.configure(x, cfg_);
  std::vector<VectorXd> xs(Z.rows());
  for (Index i = 0; i < Z.rows(); ++i) {
    step_.solve(cfg_, u + eps * Z.row(i).transpose(), sol_);
    xs[i] = sol_.x_next;
  }
  return mean(xs);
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

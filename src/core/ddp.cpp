#include "ddp.hpp"

#include <cmath>
#include <limits>

namespace rs_ocp {

namespace {
bool clamped(double x, double grad, double lower, double upper, double tol = 1e-12) {
  return (x <= lower + tol && grad > 0) || (x >= upper - tol && grad < 0);
}

// H's rows and columns idx, into out (resized to idx.size() square)
void restrict(const MatrixXd& H, const std::vector<Index>& idx, MatrixXd& out) {
  const Index n = static_cast<Index>(idx.size());
  out.resize(n, n);
  for (Index i = 0; i < n; ++i)
    for (Index j = 0; j < n; ++j) out(i, j) = H(idx[i], idx[j]);
}

// the line search's closed-loop control at node t from the state x: u_ref_t + alpha k_t + K_t (x - x_ref_t),
// clipped to the bounds
VectorXd policy_control(const Step& step, const Eigen::Ref<const RowMatrixXd>& xs_ref,
                        const Eigen::Ref<const RowMatrixXd>& us_ref, const Policy& policy, double alpha,
                        const Bounds& bounds, Index t, const VectorXd& x) {
  const Index nu = us_ref.cols();
  VectorXd u = us_ref.row(t).transpose() + alpha * policy.k.row(t).transpose() +
               policy.K.middleRows(t * nu, nu) * step.difference(xs_ref.row(t).transpose(), x);
  if (bounds.active) u = u.cwiseMax(bounds.lower).cwiseMin(bounds.upper);
  return u;
}
}  // namespace

const BoxQP& BoxQPSolver::solve(const MatrixXd& H, const VectorXd& g, const VectorXd& lower, const VectorXd& upper) {
  const Index n = g.size();
  const double tol = 1e-12, armijo = 0.1;
  VectorXd& x = out_.x;
  std::vector<bool>& free = out_.free;
  x = VectorXd::Zero(n).cwiseMax(lower).cwiseMin(upper);
  free.assign(n, false);
  auto value = [&](const VectorXd& y) {
    hy_.noalias() = H * y;
    return 0.5 * y.dot(hy_) + g.dot(y);
  };
  const double gscale = std::max(1.0, n ? g.cwiseAbs().maxCoeff() : 0.0);
  for (int it = 0; it < 100; ++it) {
    grad_.noalias() = g + H * x;
    double worst = 0.0;
    bool any = false;
    for (Index i = 0; i < n; ++i) {
      free[i] = !clamped(x[i], grad_[i], lower[i], upper[i]);
      if (free[i]) {
        any = true;
        worst = std::max(worst, std::abs(grad_[i]));
      }
    }
    if (!any || worst <= tol * gscale) break;
    idx_.clear();
    for (Index i = 0; i < n; ++i)
      if (free[i]) idx_.push_back(i);
    const Index nf = static_cast<Index>(idx_.size());
    gf_.resize(nf);
    for (Index i = 0; i < nf; ++i) gf_[i] = grad_[idx_[i]];
    restrict(H, idx_, hf_);
    lu_.compute(hf_);
    df_ = -lu_.solve(gf_);
    direction_.setZero(n);
    for (Index i = 0; i < nf; ++i) direction_[idx_[i]] = df_[i];
    double step = 1.0;
    const double current = value(x);
    bool found = false;
    while (step > 1e-10) {
      trial_ = (x + step * direction_).cwiseMax(lower).cwiseMin(upper);
      if (value(trial_) <= current + armijo * grad_.dot(trial_ - x)) {
        found = true;
        break;
      }
      step *= 0.5;
    }
    if (!found) break;
    const bool stalled = (trial_ - x).cwiseAbs().maxCoeff() <= tol * std::max(1.0, x.cwiseAbs().maxCoeff());
    x = trial_;
    if (stalled) break;
  }
  grad_.noalias() = g + H * x;
  for (Index i = 0; i < n; ++i) free[i] = !clamped(x[i], grad_[i], lower[i], upper[i]);
  return out_;
}

TrajectoryCosts trajectory_costs(CostModel& running, CostModel& terminal, const Eigen::Ref<const RowMatrixXd>& xs,
                                 const Eigen::Ref<const RowMatrixXd>& us) {
  const Index N = us.rows(), ndx = running.ndx(), nu = running.nu();
  TrajectoryCosts c;
  c.lx.setZero(N + 1, ndx);
  c.lu.setZero(N, nu);
  c.lxx.setZero((N + 1) * ndx, ndx);
  c.luu.setZero(N * nu, nu);
  c.lux.setZero(N * nu, ndx);
  CostDerivatives d;
  double cost = 0.0;
  for (Index t = 0; t < N; ++t) {
    const VectorXd u = us.row(t).transpose();
    running.derivatives(xs.row(t).transpose(), &u, d);
    cost += d.l;
    c.lx.row(t) = d.lx.transpose();
    c.lu.row(t) = d.lu.transpose();
    c.lxx.middleRows(t * ndx, ndx) = d.lxx;
    c.luu.middleRows(t * nu, nu) = d.luu;
    c.lux.middleRows(t * nu, nu) = d.lux;
  }
  terminal.derivatives(xs.row(N).transpose(), nullptr, d);
  c.lx.row(N) = d.lx.transpose();
  c.lxx.middleRows(N * ndx, ndx) = d.lxx;
  c.cost = cost + d.l;
  return c;
}

Policy backward(const Eigen::Ref<const RowMatrixXd>& fx_all, const Eigen::Ref<const RowMatrixXd>& fu_all,
                const TrajectoryCosts& c, double reg, const Eigen::Ref<const RowMatrixXd>& us, const Bounds& bounds) {
  const Index N = us.rows(), nu = us.cols(), ndx = c.lx.cols();
  Policy p;
  p.k.setZero(N, nu);
  p.K.setZero(N * nu, ndx);
  VectorXd vx = c.lx.row(N).transpose();
  MatrixXd vxx = c.lxx.middleRows(N * ndx, ndx);
  const MatrixXd eye = reg * MatrixXd::Identity(nu, nu);
  // one node's terms, sized once and reassigned at every node (the same expressions, no allocation of them)
  MatrixXd fx(ndx, ndx), fu(ndx, nu), vxx_fx(ndx, ndx), vxx_fu(ndx, nu), qxx(ndx, ndx), qux(nu, ndx),
      quu(nu, nu), quu_reg(nu, nu), K(nu, ndx), rhs(nu, 1 + ndx), sol(nu, 1 + ndx);
  VectorXd qx(ndx), qu(nu), k(nu), quu_k(nu);
  Eigen::LLT<MatrixXd> llt(nu);
  Eigen::PartialPivLU<MatrixXd> lu(nu);
  BoxQPSolver box_qp;
  for (Index t = N - 1; t >= 0; --t) {
    fx = fx_all.middleRows(t * ndx, ndx);
    fu = fu_all.middleRows(t * ndx, ndx);
    qx.noalias() = c.lx.row(t).transpose() + fx.transpose() * vx;   // (noalias: no temporary, the same sums)
    qu.noalias() = c.lu.row(t).transpose() + fu.transpose() * vx;
    vxx_fx.noalias() = vxx * fx;
    vxx_fu.noalias() = vxx * fu;
    qxx.noalias() = c.lxx.middleRows(t * ndx, ndx) + fx.transpose() * vxx_fx;
    qux.noalias() = c.lux.middleRows(t * nu, nu) + fu.transpose() * vxx_fx;
    quu.noalias() = c.luu.middleRows(t * nu, nu) + fu.transpose() * vxx_fu;
    quu_reg = quu + eye;
    llt.compute(quu_reg);
    if (llt.info() != Eigen::Success) return p;   // not positive definite
    K.setZero();
    double qu_free = 0.0;
    if (bounds.active) {
      const VectorXd lower = bounds.lower - us.row(t).transpose(), upper = bounds.upper - us.row(t).transpose();
      const BoxQP& box = box_qp.solve(quu_reg, qu, lower, upper);
      k = box.x;
      std::vector<Index> idx;
      for (Index i = 0; i < nu; ++i)
        if (box.free[i]) idx.push_back(i);
      if (!idx.empty()) {
        MatrixXd qux_free(idx.size(), ndx);
        for (std::size_t i = 0; i < idx.size(); ++i) qux_free.row(i) = qux.row(idx[i]);
        MatrixXd quu_free;
        restrict(quu_reg, idx, quu_free);
        const MatrixXd Kf = -quu_free.partialPivLu().solve(qux_free);
        for (std::size_t i = 0; i < idx.size(); ++i) K.row(idx[i]) = Kf.row(i);
      }
      for (Index i = 0; i < nu; ++i)   // ||Q_u|| on the controls not held at a bound by it
        if (!clamped(0.0, qu[i], lower[i], upper[i])) qu_free = std::max(qu_free, std::abs(qu[i]));
    } else {
      rhs.col(0) = qu;
      rhs.rightCols(ndx) = qux;
      lu.compute(quu_reg);
      sol = lu.solve(rhs);
      k = -sol.col(0);
      K = -sol.rightCols(ndx);
      qu_free = nu ? qu.cwiseAbs().maxCoeff() : 0.0;
    }
    quu_k.noalias() = quu * k;
    vx = qx + K.transpose() * (quu_k + qu) + qux.transpose() * k;
    vxx = qxx + K.transpose() * (quu * K + qux) + qux.transpose() * K;
    vxx = 0.5 * (vxx + vxx.transpose()).eval();
    p.dv1 += k.dot(qu);
    p.dv2 += 0.5 * k.dot(quu_k);
    p.qu_inf = std::max(p.qu_inf, qu_free);
    p.k.row(t) = k.transpose();
    p.K.middleRows(t * nu, nu) = K;
  }
  p.ok = true;
  return p;
}

double forward(Step& step, Smoother& smoother, CostModel& running, CostModel& terminal, const VectorXd& x0,
               const Eigen::Ref<const RowMatrixXd>& xs_ref, const Eigen::Ref<const RowMatrixXd>& us_ref,
               const Policy& policy, double alpha, const Eigen::Ref<const RowMatrixXd>& Z, Index samples,
               const SmoothingOptions& opt, const Bounds& bounds, RowMatrixXd& xs, RowMatrixXd& us_new,
               Index& stepped, RowMatrixXd* xs_true) {
  const Index N = us_ref.rows(), nu = us_ref.cols();
  const double inf = std::numeric_limits<double>::infinity();
  xs.setConstant(N + 1, x0.size(), std::numeric_limits<double>::quiet_NaN());
  us_new.setZero(N, nu);
  xs.row(0) = x0.transpose();
  Smoother::Beside beside;
  bool beside_finite = xs_true != nullptr;
  if (xs_true) {
    xs_true->setConstant(N + 1, x0.size(), std::numeric_limits<double>::quiet_NaN());
    xs_true->row(0) = x0.transpose();
  }
  double cost = 0.0;
  stepped = 0;
  smoother.start_trace(0);   // for the linearization along this rollout, if the line search takes it
  struct StopTrace {
    Smoother& s;
    ~StopTrace() { s.stop_trace(0); }
  } stop_trace{smoother};
  for (Index t = 0; t < N; ++t) {
    const VectorXd x = xs.row(t).transpose();
    const VectorXd u = policy_control(step, xs_ref, us_ref, policy, alpha, bounds, t, x);
    us_new.row(t) = u.transpose();
    cost += running.value(x, &u);
    if (beside_finite) beside.x = xs_true->row(t).transpose();
    const VectorXd x_next = smoother.next_state(x, u, Z.middleRows(t * samples, samples), opt.eps,
                                                 beside_finite ? &beside : nullptr);
    if (beside_finite) {
      beside_finite = beside.x_next.allFinite();
      if (beside_finite) xs_true->row(t + 1) = beside.x_next.transpose();
    }
    xs.row(t + 1) = x_next.transpose();
    stepped = t + 1;
    if (!std::isfinite(cost) || !x_next.allFinite()) return inf;
  }
  cost += terminal.value(xs.row(N).transpose(), nullptr);
  return std::isfinite(cost) ? cost : inf;
}

std::vector<ForwardRollout> forward_steps(Smoother& smoother, CostModel& running, CostModel& terminal,
                                          const Step& step, const VectorXd& x0,
                                          const Eigen::Ref<const RowMatrixXd>& xs_ref,
                                          const Eigen::Ref<const RowMatrixXd>& us_ref, const Policy& policy,
                                          const std::vector<double>& alphas, const Eigen::Ref<const RowMatrixXd>& Z,
                                          Index samples, const SmoothingOptions& opt, const Bounds& bounds) {
  const Index K = static_cast<Index>(alphas.size()), N = us_ref.rows(), nu = us_ref.cols(), nx = x0.size();
  const double nan = std::numeric_limits<double>::quiet_NaN(), inf = std::numeric_limits<double>::infinity();
  std::vector<ForwardRollout> out(K);
  const int threads = smoother.threads();
  smoother.on_threads([&](int w) {
    for (Index k = w; k < K; k += threads) {
      ForwardRollout& f = out[k];
      f.xs.setConstant(N + 1, nx, nan);
      f.us.setZero(N, nu);
      f.xs.row(0) = x0.transpose();
      smoother.start_trace(w);
      for (Index t = 0; t < N; ++t) {
        const VectorXd x = f.xs.row(t).transpose();
        const VectorXd u = policy_control(step, xs_ref, us_ref, policy, alphas[k], bounds, t, x);
        f.us.row(t) = u.transpose();
        const VectorXd x_next = smoother.next_state_on(w, x, u, Z.middleRows(t * samples, samples), opt.eps);
        f.xs.row(t + 1) = x_next.transpose();
        f.stepped = t + 1;
        if (!x_next.allFinite()) break;
      }
      smoother.stop_trace(w);
    }
  });
  for (ForwardRollout& f : out) {   // forward's costs, and its stop at the first non-finite cost or state
    double cost = 0.0;
    bool finite = true;
    for (Index t = 0; t < f.stepped && finite; ++t) {
      const VectorXd u = f.us.row(t).transpose();
      cost += running.value(f.xs.row(t).transpose(), &u);
      if (!std::isfinite(cost) || !f.xs.row(t + 1).allFinite()) {
        finite = false;
        f.stepped = t + 1;
        f.xs.bottomRows(N - t - 1).setConstant(nan);
        f.us.bottomRows(N - t - 1).setZero();
      }
    }
    if (finite) cost += terminal.value(f.xs.row(N).transpose(), nullptr);
    f.cost = finite && std::isfinite(cost) ? cost : inf;
  }
  return out;
}

}  // namespace rs_ocp

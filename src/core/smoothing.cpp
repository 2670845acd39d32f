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
  for (const auto& copy : copies_) retired_ += copy.contact_counts();
  copies_.assign(threads - 1, step_);
  for (auto& copy : copies_) copy.reset_contact_counts();   // step_'s own are counted on step_
  lanes_.resize(threads);
  lanes_[0].step = &step_;
  for (int w = 1; w < threads; ++w) lanes_[w].step = &copies_[w - 1];
  if (threads > 1) pool_ = std::make_unique<ThreadPool>(threads);
}

ContactCounts Smoother::contact_counts() const {
  ContactCounts sum = step_.contact_counts();
  sum += retired_;
  for (const auto& copy : copies_) sum += copy.contact_counts();
  return sum;
}

void Smoother::Samples::resize(Index M, bool derivatives) {
  xs.resize(M);
  if (derivatives) {
    fxs.resize(M);
    fus.resize(M);
  }
}

void Smoother::sample(Lane& lane, const VectorXd& u, const Eigen::Ref<const RowMatrixXd>& Z, double eps,
                      bool derivatives, Index i, Samples& out) {
  const VectorXd ui = u + eps * Z.row(i).transpose();
  lane.step->solve(lane.cfg, ui, lane.sol);
  out.xs[i] = lane.sol.x_next;
  if (derivatives) {
    lane.step->derivatives(lane.cfg, ui, lane.sol, lane.der);
    out.fxs[i] = lane.der.fx;
    out.fus[i] = lane.der.fu;
  }
}

void Smoother::samples_on(Lane& lane, const VectorXd& x, const VectorXd& u, const Eigen::Ref<const RowMatrixXd>& Z,
                          double eps, bool derivatives, Samples& out) {
  const Index M = Z.rows();
  out.resize(M, derivatives);
  Trace& trace = lane.trace;
  // traced: the true dynamics' rollouts (classical DDP's line search, one noise-free sample a node); a smoothed
  // rollout's samples are drawn anew for RDDP's linearization, and keeping M solves a node (cold memory instead
  // of one warm Solution) measured 20 % slower on the hopper's M = 16
  if (trace.on && (derivatives || M != 1 || eps != 0.0 || lane.step->warm_previous())) trace.on = false;
  if (trace.on) {   // the node traced: solved in its slot, the slots reused from rollout to rollout
    if (trace.length == static_cast<Index>(trace.nodes.size())) trace.nodes.emplace_back();
    Traced& node = trace.nodes[trace.length++];
    node.x = x;
    node.u = u + eps * Z.row(0).transpose();   // as sample() makes it
    lane.step->configure(x, node.cfg);
    lane.step->solve(node.cfg, node.u, node.sol);
    out.xs[0] = node.sol.x_next;
    return;
  }
  lane.step->configure(x, lane.cfg);
  for (Index i = 0; i < M; ++i) sample(lane, u, Z, eps, derivatives, i, out);
}

void Smoother::start_trace(int w) {
  lanes_[w].trace.length = 0;
  lanes_[w].trace.on = true;
}

void Smoother::forget() {
  for (Lane& lane : lanes_) {
    lane.trace.length = 0;
    lane.trace.on = false;
  }
}

const Smoother::Traced* Smoother::traced(Index node, const VectorXd& x, const VectorXd& u,
                                         const Eigen::Ref<const RowMatrixXd>& Z, double eps) const {
  if (!reuse_traces || Z.rows() != 1) return nullptr;   // only one-sample nodes are traced
  const VectorXd u0 = u + eps * Z.row(0).transpose();    // as sample() makes it
  for (const Lane& lane : lanes_) {
    if (node >= lane.trace.length) continue;
    const Traced& t = lane.trace.nodes[node];
    if ((t.x.array() == x.array()).all() && (t.u.array() == u0.array()).all()) return &t;
  }
  return nullptr;
}

void Smoother::from_trace(Lane& lane, const Traced& node, Samples& out) {
  out.resize(1, true);
  out.xs[0] = node.sol.x_next;
  lane.step->derivatives(node.cfg, node.u, node.sol, lane.der);
  out.fxs[0] = lane.der.fx;
  out.fus[0] = lane.der.fu;
}

void Smoother::solve_samples(const VectorXd& x, const VectorXd& u, const Eigen::Ref<const RowMatrixXd>& Z,
                             double eps, bool derivatives, Beside* beside) {
  const Index M = Z.rows();
  samples_.resize(M, derivatives);
  // the step beside, as the rollout's noise-free sample makes it (u + 0 eps)
  const auto step_beside = [&](Lane& lane) {
    lane.step->configure(beside->x, lane.cfg);
    lane.step->solve(lane.cfg, (u.array() + 0.0).matrix(), lane.sol);
    beside->x_next = lane.sol.x_next;
  };
  if (!pool_ || M + (beside != nullptr) < 2) {
    samples_on(lanes_[0], x, u, Z, eps, derivatives, samples_);
    if (beside) step_beside(lanes_[0]);
    return;
  }
  lanes_[0].trace.on = false;   // a node shared out is not traced
  // each lane takes the next task not taken (a contact solve can take 100x another's time): task 0 is the step
  // beside, if any, then the samples, each lane configured at x before its first sample; what a task gives does
  // not depend on the lane that computes it
  const Index first = beside ? 0 : 1;
  std::atomic<Index> next{first};
  const std::function<void(int)> task = [&](int w) {
    Lane& lane = lanes_[w];
    bool configured = false;
    for (Index i = next.fetch_add(1); i <= M; i = next.fetch_add(1)) {
      if (i == 0) {
        step_beside(lane);
        continue;
      }
      if (!configured) {
        lane.step->configure(x, lane.cfg);
        configured = true;
      }
      sample(lane, u, Z, eps, derivatives, i - 1, samples_);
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
  node_on(nullptr, x, u, Z, opt, out, node);
}

void Smoother::node_on(Lane* lane, const VectorXd& x, const VectorXd& u, const Eigen::Ref<const RowMatrixXd>& Z,
                       const SmoothingOptions& opt, Estimates& out, Index node) {
  const Index M = Z.rows(), ndx = 2 * step_.nv(), nu = step_.nu();
  const double nan = std::numeric_limits<double>::quiet_NaN();
  Samples* got = lane ? &lane->own : &samples_;
  const Traced* done = opt.derivatives && !opt.zero_order ? traced(node, x, u, Z, opt.eps) : nullptr;
  if (done) {
    from_trace(lane ? *lane : lanes_[0], *done, *got);
  } else if (lane) {
    samples_on(*lane, x, u, Z, opt.eps, opt.derivatives, *got);
  } else {
    solve_samples(x, u, Z, opt.eps, opt.derivatives);
  }
  const std::vector<VectorXd>& xs = got->xs;
  std::vector<MatrixXd>& fus = got->fus;
  MatrixXd fx_sum = MatrixXd::Zero(ndx, ndx);
  if (opt.derivatives)
    for (Index i = 0; i < M; ++i) fx_sum += got->fxs[i];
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
    Lane& nominal_lane = lane ? *lane : lanes_[0];
    if (!lane && pool_ && M >= 2) step_.configure(x, nominal_lane.cfg);   // lane 0 may have taken no sample
    nominal_lane.step->solve(nominal_lane.cfg, u, nominal_lane.sol);
    const VectorXd nominal = nominal_lane.sol.x_next;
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
                              double eps, Beside* beside) {
  solve_samples(x, u, Z, eps, false, beside);
  return mean(samples_.xs);
}

VectorXd Smoother::next_state_on(int w, const VectorXd& x, const VectorXd& u,
                                 const Eigen::Ref<const RowMatrixXd>& Z, double eps) {
  Lane& lane = lanes_[w];
  samples_on(lane, x, u, Z, eps, false, lane.own);
  return mean(lane.own.xs);
}

void Smoother::on_threads(const std::function<void(int)>& task) {
  if (pool_)
    pool_->run(task);
  else
    task(0);
}

void Smoother::evaluate(const Eigen::Ref<const RowMatrixXd>& xs, const Eigen::Ref<const RowMatrixXd>& us,
                        const Eigen::Ref<const RowMatrixXd>& Z, Index samples, const SmoothingOptions& opt,
                        Estimates& out) {
  const Index N = us.rows();
  out.resize(N, xs.cols(), 2 * step_.nv(), step_.nu(), opt);
  if (!pool_ || N < 2) {
    for (Index t = 0; t < N; ++t)
      node(xs.row(t).transpose(), us.row(t).transpose(), Z.middleRows(t * samples, samples), opt, out, t);
    return;
  }
  // the nodes do not depend on one another here: each lane takes the next node not taken and writes its rows
  std::atomic<Index> next{0};
  const std::function<void(int)> task = [&](int w) {
    for (Index t = next.fetch_add(1); t < N; t = next.fetch_add(1))
      node_on(&lanes_[w], xs.row(t).transpose(), us.row(t).transpose(), Z.middleRows(t * samples, samples), opt,
              out, t);
  };
  pool_->run(task);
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

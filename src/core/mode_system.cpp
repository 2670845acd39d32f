// The mode system (see step.hpp; the reference is src/rs_ocp/dynamics/mode_system.py): the modes of PGS's
// impulses, the equations of a mode assignment, and the polish that searches the modes whose exact solution
// satisfies every inequality. A file of its own so that the build compiles it beside step.cpp.
#include "step.hpp"

#include <algorithm>
#include <cmath>
#include <deque>
#include <set>

namespace rs_ocp {

namespace {
constexpr double kResidualRounding = 1e-14;   // mode_system.RESIDUAL_ROUNDING

std::pair<double, double> tolerances(double solver_tol, const VectorXd& lam) {
  double scale = 1.0;
  for (Index i = 0; i < lam.size(); ++i) scale = std::max(scale, std::abs(lam[i]));
  return {1e3 * solver_tol * scale, 1e3 * solver_tol};
}
}  // namespace

void Step::identify(const VectorXd& lam, const VectorXd& c, std::vector<int>& modes) const {
  auto [lam_tol, vel_tol] = tolerances(tol_, lam);
  modes.assign(n_units_, 0);
  for (std::size_t i = 0; i < pieces_.size(); ++i) pieces_[i]->identify(lam, c, lam_tol, vel_tol, unit_modes(modes, i));
}

void Step::rows(const VectorXd& lam_ref, const std::vector<int>& modes, Rows& out) const {
  RowTypes& types = modes_work_.types;
  types.velocity.assign(nc_, 0);
  types.fixed.assign(nc_, 0);
  types.target.assign(nc_, 0.0);
  out.V.clear();
  out.fixed.clear();
  out.target.clear();
  out.own.clear();
  for (std::size_t i = 0; i < pieces_.size(); ++i)
    if (pieces_[i]->row_types(lam_ref, unit_modes(modes, i), types)) out.own.push_back(static_cast<int>(i));
  out.free.clear();
  out.position.assign(nc_, -1);
  for (Index r = 0; r < nc_; ++r) {
    if (types.velocity[r]) out.V.push_back(r);
    if (types.fixed[r]) {
      out.fixed.push_back(r);
      out.target.push_back(types.target[r]);
    } else {
      out.position[r] = static_cast<Index>(out.free.size());
      out.free.push_back(r);
    }
  }
}

void Step::own_equations(const Rows& rows, const VectorXd& lam, const VectorXd& c, const MatrixXd& G,
                         const MatrixXd* C, const std::vector<int>& modes, OwnEquations& out) const {
  Index n = 0;
  for (int i : rows.own) n += pieces_[i]->own_equation_count(unit_modes(modes, i));
  out.rows.clear();
  out.F.resize(n);
  out.H.setZero(n, nc_);
  if (C) out.R.setZero(n, C->cols());
  Index k = 0;
  for (int i : rows.own) {
    pieces_[i]->own_equations(lam, c, G, C, k, out);
    k += pieces_[i]->own_equation_count(unit_modes(modes, i));
  }
}

void Step::selection(const Configuration& cfg, const std::vector<Index>& V, const VectorXd& lam_ref,
                     const std::vector<int>& modes, Selection& sel) const {
  sel.clear();
  sel.V = V;
  const Index k = static_cast<Index>(V.size()), nv = model_.nv;
  if (k == 0) return;
  std::shared_ptr<const Basis>& cached = cfg.bases[V];
  if (!cached) {
    auto basis = std::make_shared<Basis>();
    MatrixXd JV(k, nv);
    for (Index i = 0; i < k; ++i) JV.row(i) = cfg.J.row(V[i]);
    Eigen::JacobiSVD<MatrixXd> svd(JV, Eigen::ComputeFullU | Eigen::ComputeFullV);
    const VectorXd& s = svd.singularValues();
    const double smax = s.size() ? std::max(s.maxCoeff(), 1e-300) : 1e-300;
    Index rank = 0;
    for (Index i = 0; i < s.size(); ++i) rank += s[i] > 1e-9 * smax;
    basis->B = svd.matrixU().leftCols(rank);
    basis->N = svd.matrixU().rightCols(k - rank);
    basis->Wt = svd.matrixV().leftCols(rank).transpose();
    basis->s = s.head(rank);
    cached = std::move(basis);
  }
  sel.basis = cached;
  if (sel.N().cols()) {
    double largest = 0.0;
    for (std::size_t i = 0; i < pieces_.size(); ++i) {
      const Index row = pieces_[i]->sliding_normal_row(unit_modes(modes, i));
      auto it = row < 0 ? V.end() : std::find(V.begin(), V.end(), row);
      if (it != V.end()) largest = std::max(largest, sel.N().row(it - V.begin()).cwiseAbs().maxCoeff());
    }
    sel.coupled = largest > 1e-9;
  }
  VectorXd& lam_V = modes_work_.selection_lamV;   // lam_ref's velocity rows (solve_modes' lamV is its own)
  lam_V.resize(k);
  for (Index i = 0; i < k; ++i) lam_V[i] = lam_ref[V[i]];
  if (sel.coupled) sel.target.setZero(sel.N().cols());
  else sel.target.noalias() = sel.N().transpose() * lam_V;
}

void Step::system(const Selection& sel, const Rows& rows, const MatrixXd& G, const OwnEquations& own,
                  MatrixXd& out) const {
  const Index n = static_cast<Index>(rows.free.size()), r = sel.B().cols(), k = static_cast<Index>(sel.V.size());
  out.setZero(n, n);
  MatrixXd& GV = modes_work_.GV;   // G's velocity rows on the free columns (k, n)
  GV.resize(k, n);
  for (Index i = 0; i < k; ++i) {
    for (Index j = 0; j < n; ++j) GV(i, j) = G(sel.V[i], rows.free[j]);
    out.block(r, rows.position[sel.V[i]], k - r, 1) = sel.N().row(i).transpose();
  }
  out.topRows(r).noalias() = sel.B().transpose() * GV;
  for (Index m = 0; m < own.H.rows(); ++m)
    for (Index j = 0; j < n; ++j) out(k + m, j) = own.H(m, rows.free[j]);
}

bool Step::contradicts(const VectorXd& lam, const VectorXd& c, const std::vector<int>& modes, double lam_tol,
                       double vel_tol, std::vector<Violation>& reasons) const {
  reasons.assign(n_units_, Violation::none);
  for (std::size_t i = 0; i < pieces_.size(); ++i)
    pieces_[i]->violations(lam, c, unit_modes(modes, i), lam_tol, vel_tol, reasons.data() + unit_start_[i]);
  return std::any_of(reasons.begin(), reasons.end(), [](Violation r) { return r != Violation::none; });
}

bool Step::contradicted(const VectorXd& lam, const VectorXd& c, const std::vector<int>& modes) const {
  auto [lam_tol, vel_tol] = tolerances(tol_, lam);
  return contradicts(lam, c, modes, lam_tol, vel_tol, modes_work_.iterate_reasons);
}

bool Step::solve_modes(const Configuration& cfg, const VectorXd& g, const VectorXd& lam_pgs,
                       const std::vector<int>& modes, double lam_tol, double vel_tol, VectorXd& lam, VectorXd& c,
                       Selection& sel, Eigen::PartialPivLU<MatrixXd>& lu, bool& linear, bool& at_iterate,
                       std::string& why) const {
  ModeWork& w = modes_work_;
  Rows& rw = w.rows;
  rows(lam_pgs, modes, rw);
  selection(cfg, rw.V, lam_pgs, modes, sel);
  linear = rw.own.empty();
  lam = lam_pgs;
  for (std::size_t i = 0; i < rw.fixed.size(); ++i) lam[rw.fixed[i]] = rw.target[i];   // the fixed impulses are known
  if (!newton(cfg, g, rw, sel, modes, linear ? 1 : 60, lam_tol, vel_tol, lam, c, lu, at_iterate, why)) return false;
  // a root with a friction along its slip: once more from it with those frictions against their slip
  VectorXd& start = w.turned;
  start = lam;
  bool turned = false;
  for (std::size_t i = 0; i < pieces_.size(); ++i)
    turned = pieces_[i]->against_slip(lam, c, unit_modes(modes, i), vel_tol, start) || turned;
  if (!turned) return true;
  VectorXd& root_c = w.root_c;
  std::swap(w.root, lam);
  root_c = c;
  lam = start;
  bool again_at_iterate = false;
  std::string again_why;
  if (newton(cfg, g, rw, sel, modes, 60, lam_tol, vel_tol, lam, c, lu, again_at_iterate, again_why)) return true;
  std::swap(w.root, lam);   // the first root, as without the second start (lu is used only where linear)
  c = root_c;
  return true;
}

bool Step::newton(const Configuration& cfg, const VectorXd& g, const Rows& rw, const Selection& sel,
                  const std::vector<int>& modes, int iterations, double lam_tol, double vel_tol, VectorXd& lam,
                  VectorXd& c, Eigen::PartialPivLU<MatrixXd>& lu, bool& at_iterate, std::string& why) const {
  ModeWork& w = modes_work_;
  at_iterate = false;
  w.newton_norms.clear();
  const bool linear = rw.own.empty();
  const Index r = sel.B().cols(), k = static_cast<Index>(rw.V.size()), n = static_cast<Index>(rw.free.size());
  VectorXd &residual = w.residual, &cV = w.cV, &lamV = w.lamV, &step = w.step;
  MatrixXd& sys = w.sys;
  OwnEquations& own = w.own;
  residual.resize(n);
  cV.resize(k);
  lamV.resize(k);
  for (int it = 0; it < iterations; ++it) {
    c.noalias() = cfg.G * lam;
    c += g;
    own_equations(rw, lam, c, cfg.G, nullptr, modes, own);
    for (Index i = 0; i < k; ++i) {
      cV[i] = c[rw.V[i]];
      lamV[i] = lam[rw.V[i]];
    }
    residual.head(r).noalias() = sel.B().transpose() * cV;
    residual.segment(r, k - r).noalias() = sel.N().transpose() * lamV;
    residual.segment(r, k - r) -= sel.target;
    residual.tail(own.F.size()) = own.F;
    system(sel, rw, cfg.G, own, sys);
    if (!residual.allFinite() || !sys.allFinite()) {
      why = "a sliding contact's tangential velocity went through zero";
      return false;
    }
    const double norm = residual.size() ? residual.cwiseAbs().maxCoeff() : 0.0;
    if (!linear && it >= kStallWindow && !(norm < w.newton_norms[it - kStallWindow]) &&
        contradicts(lam, c, modes, lam_tol, vel_tol, w.iterate_reasons)) {
      why = "Newton on the sliding contacts stalls at impulses that contradict their modes";
      at_iterate = true;
      return false;
    }
    w.newton_norms.push_back(norm);
    lu.compute(sys);
    if (!(std::abs(lu.determinant()) > 0.0)) {
      why = "singular mode system";
      return false;
    }
    step.noalias() = lu.solve(residual);
    // converged: a step at rounding level, or equations already met to rounding (an ill-conditioned system,
    // e.g. four coplanar feet, leaves steps of 1e-13 that never shrink further)
    const double scale = 1.0 + (lam.size() ? lam.cwiseAbs().maxCoeff() + c.cwiseAbs().maxCoeff() : 0.0);
    const bool at_rounding = norm <= kResidualRounding * scale;
    for (Index j = 0; j < n; ++j) lam[rw.free[j]] -= step[j];
    if (!lam.allFinite()) {
      why = "non-finite mode-system solution";
      return false;
    }
    const double step_max = step.size() ? step.cwiseAbs().maxCoeff() : 0.0;
    const double lam_max = lam.size() ? lam.cwiseAbs().maxCoeff() : 0.0;
    if (linear || at_rounding || step_max <= 1e-15 + 1e-13 * lam_max) {
      c.noalias() = cfg.G * lam;
      c += g;
      return true;
    }
  }
  why = "Newton on the sliding contacts did not converge";
  c.noalias() = cfg.G * lam;
  c += g;
  at_iterate = true;
  return false;
}

// The search over mode sets, in the order of mode_system.polish (breadth first, at most max_systems mode
// systems). The queue is a vector read from `head` whose entries stay (the solved ones are `seen`), its buffers
// kept between calls: a step whose first mode set holds allocates nothing here.
bool Step::polish(const Configuration& cfg, const VectorXd& g, Solution& sol, std::size_t max_systems) {
  ModeWork& w = modes_work_;
  w.lam_pgs = sol.lam;
  w.c_pgs.noalias() = cfg.G * w.lam_pgs;
  w.c_pgs += g;
  const VectorXd &lam_pgs = w.lam_pgs, &c_pgs = w.c_pgs;
  auto [lam_tol, vel_tol] = tolerances(tol_, lam_pgs);
  std::vector<std::vector<int>>& queue = w.queue;
  std::size_t head = 0, size = 0;
  w.seen.clear();   // indices into queue of the mode sets solved
  std::string first_reason;
  auto push = [&](const std::vector<int>& modes) -> std::vector<int>& {   // modes: not an entry of queue
    if (size == queue.size()) queue.emplace_back();
    queue[size] = modes;
    return queue[size++];
  };
  auto stuck_children = [&](const std::vector<int>& modes) {   // the slowest sliding contact sticks
    std::vector<std::pair<double, std::size_t>> found;
    double speed = 0.0;
    for (std::size_t i = 0; i < pieces_.size(); ++i)
      if (pieces_[i]->sliding_speed(c_pgs, unit_modes(modes, i), speed)) found.push_back({speed, i});
    std::sort(found.begin(), found.end());
    for (auto& [slowest, i] : found) pieces_[i]->stick(unit_modes(push(modes), i));
  };
  // the mode sets that mend w.reasons: all violated units at once on their first alternative (when more than
  // one), then each violated unit on each of its alternatives (mode_system._repaired)
  auto repaired_children = [&](const std::vector<int>& modes) {
    std::vector<std::pair<Index, std::vector<int>>> violated;
    for (std::size_t i = 0; i < pieces_.size(); ++i) {
      for (Index unit = unit_start_[i]; unit < unit_start_[i] + pieces_[i]->units(); ++unit) {
        if (w.reasons[unit] == Violation::none) continue;
        std::vector<int> alts = pieces_[i]->repairs(w.reasons[unit]);
        if (!alts.empty()) violated.push_back({unit, alts});
      }
    }
    if (violated.size() > 1) {
      std::vector<int>& child = push(modes);
      for (auto& [unit, alts] : violated) child[unit] = alts[0];
    }
    for (auto& [unit, alts] : violated)
      for (int alt : alts) push(modes)[unit] = alt;
  };

  push(sol.modes);
  while (head < size && w.seen.size() < max_systems) {
    w.current = queue[head++];
    const std::vector<int>& current = w.current;
    if (std::any_of(w.seen.begin(), w.seen.end(), [&](std::size_t j) { return queue[j] == current; })) continue;
    w.seen.push_back(head - 1);
    VectorXd &lam = w.lam, &c = w.c;
    Selection& sel = w.sel;
    std::string why;
    bool linear = false, at_iterate = false;
    if (!solve_modes(cfg, g, lam_pgs, current, lam_tol, vel_tol, lam, c, sel, sol.lu, linear, at_iterate, why)) {
      if (first_reason.empty()) first_reason = why;
      if (at_iterate && contradicts(lam, c, current, lam_tol, vel_tol, w.reasons)) repaired_children(current);
      stuck_children(current);
      continue;
    }
    double misfit = 0.0;
    for (Index r : sel.V) misfit = std::max(misfit, std::abs(c[r]));
    if (!sel.V.empty() && misfit > vel_tol) {
      if (first_reason.empty()) first_reason = "velocity rows that cannot all be held";
      // releases (fastest first), then a sticking contact sliding, then a sliding one sticking
      std::vector<std::pair<double, std::size_t>> found;
      double speed = 0.0;
      for (std::size_t i = 0; i < pieces_.size(); ++i)
        if (pieces_[i]->release_speed(c, unit_modes(current, i), vel_tol, speed)) found.push_back({speed, i});
      std::sort(found.rbegin(), found.rend());
      for (auto& [fastest, i] : found) pieces_[i]->release(c, vel_tol, unit_modes(push(current), i));
      for (std::size_t i = 0; i < pieces_.size(); ++i) {
        std::vector<int>& child = push(current);
        if (!pieces_[i]->slip(unit_modes(child, i))) --size;   // no sticking unit to slide: not a child
      }
      stuck_children(current);
      continue;
    }
    if (!contradicts(lam, c, current, lam_tol, vel_tol, w.reasons)) {
      sol.lam = lam;
      sol.modes = current;
      std::swap(sol.selection, sel);
      sol.factorized = linear;
      return true;
    }
    if (first_reason.empty()) {
      std::set<std::string> distinct;
      for (Violation r : w.reasons)
        if (r != Violation::none) distinct.insert(message(r));
      first_reason = "the polished impulse contradicts its modes (";
      bool first = true;
      for (const auto& r : distinct) {
        first_reason += (first ? "" : "; ") + r;
        first = false;
      }
      first_reason += ")";
    }
    repaired_children(current);
    stuck_children(current);
  }
  sol.polished = false;
  sol.selection.clear();
  sol.fallback = first_reason.empty() ? "no consistent modes found" : first_reason;
  return false;
}

}  // namespace rs_ocp

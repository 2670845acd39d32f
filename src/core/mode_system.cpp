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

Step::Rows Step::rows(const VectorXd& lam_ref, const std::vector<int>& modes) const {
  RowTypes types{std::vector<char>(nc_, 0), std::vector<char>(nc_, 0), std::vector<double>(nc_, 0.0)};
  Rows out;
  for (std::size_t i = 0; i < pieces_.size(); ++i)
    if (pieces_[i]->row_types(lam_ref, unit_modes(modes, i), types)) out.own.push_back(static_cast<int>(i));
  for (Index r = 0; r < nc_; ++r) {
    if (types.velocity[r]) out.V.push_back(r);
    if (types.fixed[r]) {
      out.fixed.push_back(r);
      out.target.push_back(types.target[r]);
    }
  }
  return out;
}

OwnEquations Step::own_equations(const Rows& rows, const VectorXd& lam, const VectorXd& c, const MatrixXd& G,
                                 const MatrixXd* C, const std::vector<int>& modes) const {
  Index n = 0;
  for (int i : rows.own) n += pieces_[i]->own_equation_count(unit_modes(modes, i));
  OwnEquations out;
  out.F.resize(n);
  out.H.setZero(n, nc_);
  if (C) out.R.setZero(n, C->cols());
  Index k = 0;
  for (int i : rows.own) {
    pieces_[i]->own_equations(lam, c, G, C, k, out);
    k += pieces_[i]->own_equation_count(unit_modes(modes, i));
  }
  return out;
}

Selection Step::selection(const Configuration& cfg, const std::vector<Index>& V, const VectorXd& lam_ref,
                          const std::vector<int>& modes) const {
  Selection sel;
  sel.V = V;
  const Index k = static_cast<Index>(V.size()), nv = model_.nv;
  if (k == 0) return sel;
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
  VectorXd lam_V(k);
  for (Index i = 0; i < k; ++i) lam_V[i] = lam_ref[V[i]];
  sel.target = sel.coupled ? VectorXd::Zero(sel.N().cols()) : VectorXd(sel.N().transpose() * lam_V);
  return sel;
}

void Step::system(const Selection& sel, const Rows& rows, const MatrixXd& G, const OwnEquations& own,
                  MatrixXd& out) const {
  out.setZero(nc_, nc_);
  const Index r = sel.B().cols(), k = static_cast<Index>(sel.V.size());
  for (Index i = 0; i < k; ++i) {
    out.topRows(r) += sel.B().row(i).transpose() * G.row(sel.V[i]);
    out.block(r, sel.V[i], k - r, 1) = sel.N().row(i).transpose();
  }
  const Index nf = static_cast<Index>(rows.fixed.size());
  for (Index i = 0; i < nf; ++i) out(k + i, rows.fixed[i]) = 1.0;
  out.bottomRows(own.H.rows()) = own.H;
}

bool Step::solve_modes(const Configuration& cfg, const VectorXd& g, const VectorXd& lam_pgs,
                       const std::vector<int>& modes, VectorXd& lam, VectorXd& c, Selection& sel,
                       Eigen::PartialPivLU<MatrixXd>& lu, bool& linear, std::string& why) const {
  Rows rw = rows(lam_pgs, modes);
  sel = selection(cfg, rw.V, lam_pgs, modes);
  linear = rw.own.empty();
  const Index r = sel.B().cols(), k = static_cast<Index>(rw.V.size()), nf = static_cast<Index>(rw.fixed.size());
  lam = lam_pgs;
  const int iterations = linear ? 1 : 60;
  VectorXd residual(nc_), cV(k), lamV(k), step(nc_);
  MatrixXd sys(nc_, nc_);
  for (int it = 0; it < iterations; ++it) {
    c.noalias() = cfg.G * lam;
    c += g;
    OwnEquations own = own_equations(rw, lam, c, cfg.G, nullptr, modes);
    for (Index i = 0; i < k; ++i) {
      cV[i] = c[rw.V[i]];
      lamV[i] = lam[rw.V[i]];
    }
    residual.head(r).noalias() = sel.B().transpose() * cV;
    residual.segment(r, k - r).noalias() = sel.N().transpose() * lamV;
    residual.segment(r, k - r) -= sel.target;
    for (Index i = 0; i < nf; ++i) residual[k + i] = lam[rw.fixed[i]] - rw.target[i];
    residual.tail(own.F.size()) = own.F;
    system(sel, rw, cfg.G, own, sys);
    if (!residual.allFinite() || !sys.allFinite()) {
      why = "a sliding contact's tangential velocity went through zero";
      return false;
    }
    lu.compute(sys);
    if (!(std::abs(lu.determinant()) > 0.0)) {
      why = "singular mode system";
      return false;
    }
    step = lu.solve(residual);
    lam -= step;
    if (!lam.allFinite()) {
      why = "non-finite mode-system solution";
      return false;
    }
    const double step_max = step.size() ? step.cwiseAbs().maxCoeff() : 0.0;
    const double lam_max = lam.size() ? lam.cwiseAbs().maxCoeff() : 0.0;
    if (linear || step_max <= 1e-15 + 1e-13 * lam_max) {
      c = cfg.G * lam + g;
      return true;
    }
  }
  why = "Newton on the sliding contacts did not converge";
  return false;
}

// The search over mode sets, in the order of mode_system.polish (breadth first, at most 24 mode systems)
void Step::polish(const Configuration& cfg, const VectorXd& g, Solution& sol) {
  const VectorXd lam_pgs = sol.lam;
  const VectorXd c_pgs = cfg.G * lam_pgs + g;
  auto [lam_tol, vel_tol] = tolerances(tol_, lam_pgs);
  std::deque<std::vector<int>> queue{sol.modes};
  std::set<std::vector<int>> seen;
  std::string first_reason;

  auto stuck_children = [&](const std::vector<int>& modes) {   // the slowest sliding contact sticks
    std::vector<std::pair<double, std::size_t>> found;
    double speed = 0.0;
    for (std::size_t i = 0; i < pieces_.size(); ++i)
      if (pieces_[i]->sliding_speed(c_pgs, unit_modes(modes, i), speed)) found.push_back({speed, i});
    std::sort(found.begin(), found.end());
    for (auto& [slowest, i] : found) {
      std::vector<int> child = modes;
      pieces_[i]->stick(unit_modes(child, i));
      queue.push_back(child);
    }
  };

  while (!queue.empty() && seen.size() < 24) {
    std::vector<int> current = queue.front();
    queue.pop_front();
    if (seen.count(current)) continue;
    seen.insert(current);
    VectorXd lam, c;
    Selection sel;
    std::string why;
    bool linear = false;
    if (!solve_modes(cfg, g, lam_pgs, current, lam, c, sel, sol.lu, linear, why)) {
      if (first_reason.empty()) first_reason = why;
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
      for (auto& [fastest, i] : found) {
        std::vector<int> child = current;
        pieces_[i]->release(c, vel_tol, unit_modes(child, i));
        queue.push_back(child);
      }
      for (std::size_t i = 0; i < pieces_.size(); ++i) {
        std::vector<int> child = current;
        if (pieces_[i]->slip(unit_modes(child, i))) queue.push_back(child);
      }
      stuck_children(current);
      continue;
    }
    std::vector<const char*> reasons(n_units_, nullptr);
    for (std::size_t i = 0; i < pieces_.size(); ++i)
      pieces_[i]->violations(lam, c, unit_modes(current, i), lam_tol, vel_tol, reasons.data() + unit_start_[i]);
    std::vector<std::pair<Index, std::vector<int>>> violated;
    std::set<std::string> distinct;
    for (std::size_t i = 0; i < pieces_.size(); ++i) {
      for (Index unit = unit_start_[i]; unit < unit_start_[i] + pieces_[i]->units(); ++unit) {
        if (!reasons[unit]) continue;
        distinct.insert(reasons[unit]);
        std::vector<int> alts = pieces_[i]->repairs(reasons[unit]);
        if (!alts.empty()) violated.push_back({unit, alts});
      }
    }
    if (distinct.empty()) {
      sol.lam = lam;
      sol.modes = current;
      sol.selection = sel;
      sol.factorized = linear;
      return;
    }
    if (first_reason.empty()) {
      first_reason = "the polished impulse contradicts its modes (";
      bool first = true;
      for (const auto& r : distinct) {
        first_reason += (first ? "" : "; ") + r;
        first = false;
      }
      first_reason += ")";
    }
    if (violated.size() > 1) {
      std::vector<int> child = current;
      for (auto& [unit, alts] : violated) child[unit] = alts[0];
      queue.push_back(child);
    }
    for (auto& [unit, alts] : violated) {
      for (int alt : alts) {
        std::vector<int> child = current;
        child[unit] = alt;
        queue.push_back(child);
      }
    }
    stuck_children(current);
  }
  sol.polished = false;
  sol.fallback = first_reason.empty() ? "no consistent modes found" : first_reason;
}

}  // namespace rs_ocp

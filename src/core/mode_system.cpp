// The mode system (see step.hpp; the reference is src/rs_ocp/dynamics/mode_system.py): the modes of PGS's
// impulses, the equations of a mode assignment, and the polish that searches the modes whose exact solution
// satisfies every inequality. A file of its own so that the build compiles it beside step.cpp.
#include "step.hpp"

#include <algorithm>
#include <cmath>
#include <deque>
#include <limits>
#include <set>
#include <stdexcept>

namespace rs_ocp {

namespace {
const char* kApproaching = "separated contact approaching the ground";
const char* kNegativeNormal = "negative normal impulse";
const char* kOutsideCone = "sticking impulse outside the friction cone";
const char* kContactNotOpposed = "sliding contact not opposed by its friction";
const char* kBeyondFriction = "stuck impulse beyond the friction level";
const char* kJointNotOpposed = "sliding joint not opposed by its friction";
const char* kNegativeLimit = "negative limit impulse";
const char* kCrossed = "inactive limit being crossed";

// the modes a violated unit may take instead (Constraint.repairs)
std::vector<int> repairs(const std::string& reason) {
  if (reason == kApproaching) return {sticking, sliding};
  if (reason == kNegativeNormal) return {separated};
  if (reason == kOutsideCone) return {sliding};
  if (reason == kContactNotOpposed) return {sticking};
  if (reason == kBeyondFriction) return {slipping};
  if (reason == kJointNotOpposed) return {stuck};
  if (reason == kNegativeLimit) return {inactive};
  if (reason == kCrossed) return {active};
  return {};
}

std::pair<double, double> tolerances(double solver_tol, const VectorXd& lam) {
  double scale = 1.0;
  for (Index i = 0; i < lam.size(); ++i) scale = std::max(scale, std::abs(lam[i]));
  return {1e3 * solver_tol * scale, 1e3 * solver_tol};
}
}  // namespace

void Step::identify(const VectorXd& lam, const VectorXd& c, std::vector<int>& modes) const {
  auto [lam_tol, vel_tol] = tolerances(tol_, lam);
  modes.assign(n_units_, 0);
  for (std::size_t i = 0; i < pieces_.size(); ++i) {
    const Piece& p = pieces_[i];
    const Index u0 = unit_start_[i], r0 = p.start;
    if (p.kind == Kind::contact) {
      const double ln = lam[r0 + 2], lt = std::hypot(lam[r0], lam[r0 + 1]);
      if (ln <= lam_tol) modes[u0] = separated;
      else if (lt < p.mu * ln - lam_tol) modes[u0] = sticking;
      else modes[u0] = std::hypot(c[r0], c[r0 + 1]) > vel_tol ? sliding : sticking;
    } else if (p.kind == Kind::friction) {
      for (Index r = 0; r < p.size; ++r)
        modes[u0 + r] = std::abs(lam[r0 + r]) >= p.bound[r] - lam_tol && std::abs(c[r0 + r]) > vel_tol
                            ? slipping : stuck;
    } else {
      for (Index r = 0; r < p.size; ++r) modes[u0 + r] = lam[r0 + r] > lam_tol ? active : inactive;
    }
  }
}

Step::Rows Step::rows(const VectorXd& lam_ref, const std::vector<int>& modes) const {
  std::vector<char> velocity(nc_, 0), fixed(nc_, 0);
  std::vector<double> target(nc_, 0.0);
  Rows out;
  for (std::size_t i = 0; i < pieces_.size(); ++i) {
    const Piece& p = pieces_[i];
    const Index u0 = unit_start_[i], r0 = p.start;
    if (p.kind == Kind::contact) {
      const int m = modes[u0];
      if (m == separated) {
        fixed[r0] = fixed[r0 + 1] = fixed[r0 + 2] = 1;
      } else if (m == sticking) {
        velocity[r0] = velocity[r0 + 1] = velocity[r0 + 2] = 1;
      } else {
        velocity[r0 + 2] = 1;
        if (p.mu == 0.0) fixed[r0] = fixed[r0 + 1] = 1;   // frictionless: lambda_T = 0
        else out.own.push_back(static_cast<int>(i));
      }
    } else {
      for (Index r = 0; r < p.size; ++r) {
        const int m = modes[u0 + r];
        if (m == stuck || m == active) {
          velocity[r0 + r] = 1;
        } else {
          fixed[r0 + r] = 1;
          if (m == slipping) target[r0 + r] = p.bound[r] * ((lam_ref[r0 + r] > 0) - (lam_ref[r0 + r] < 0));
        }
      }
    }
  }
  for (Index r = 0; r < nc_; ++r) {
    if (velocity[r]) out.V.push_back(r);
    if (fixed[r]) {
      out.fixed.push_back(r);
      out.target.push_back(target[r]);
    }
  }
  return out;
}

Step::Own Step::own_equations(const Rows& rows, const VectorXd& lam, const VectorXd& c, const MatrixXd& G,
                              const MatrixXd* C, const std::vector<int>& modes) const {
  (void)modes;
  Own out;
  const Index n = 2 * static_cast<Index>(rows.own.size());
  out.F.resize(n);
  out.H.setZero(n, nc_);
  if (C) out.R.setZero(n, C->cols());
  Index k = 0;
  for (int i : rows.own) {
    const Piece& p = pieces_[i];
    const Index x = p.start, y = p.start + 1, nrow = p.start + 2;
    const double norm = std::hypot(lam[x], lam[y]);
    out.rows.push_back(x);
    out.rows.push_back(y);
    out.F[k] = norm - p.mu * lam[nrow];
    out.F[k + 1] = c[x] * lam[y] - c[y] * lam[x];
    out.H(k, x) = lam[x] / norm;
    out.H(k, y) = lam[y] / norm;
    out.H(k, nrow) = -p.mu;
    out.H.row(k + 1) = lam[y] * G.row(x) - lam[x] * G.row(y);
    out.H(k + 1, x) -= c[y];
    out.H(k + 1, y) += c[x];
    if (C) out.R.row(k + 1) = lam[y] * C->row(x) - lam[x] * C->row(y);
    k += 2;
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
      const Piece& p = pieces_[i];
      if (p.kind != Kind::contact || modes[unit_start_[i]] != sliding) continue;
      auto it = std::find(V.begin(), V.end(), p.start + 2);
      if (it != V.end()) largest = std::max(largest, sel.N().row(it - V.begin()).cwiseAbs().maxCoeff());
    }
    sel.coupled = largest > 1e-9;
  }
  VectorXd lam_V(k);
  for (Index i = 0; i < k; ++i) lam_V[i] = lam_ref[V[i]];
  sel.target = sel.coupled ? VectorXd::Zero(sel.N().cols()) : VectorXd(sel.N().transpose() * lam_V);
  return sel;
}

void Step::system(const Selection& sel, const Rows& rows, const MatrixXd& G, const Own& own, MatrixXd& out) const {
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
                       std::string& why) const {
  Rows rw = rows(lam_pgs, modes);
  sel = selection(cfg, rw.V, lam_pgs, modes);
  const bool linear = rw.own.empty();
  const Index r = sel.B().cols(), k = static_cast<Index>(rw.V.size()), nf = static_cast<Index>(rw.fixed.size());
  lam = lam_pgs;
  const int iterations = linear ? 1 : 60;
  VectorXd residual(nc_), cV(k), lamV(k), step(nc_);
  MatrixXd sys(nc_, nc_);
  Eigen::PartialPivLU<MatrixXd> lu(nc_);
  for (int it = 0; it < iterations; ++it) {
    c.noalias() = cfg.G * lam;
    c += g;
    Own own = own_equations(rw, lam, c, cfg.G, nullptr, modes);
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

void Step::violations(const VectorXd& lam, const VectorXd& c, const std::vector<int>& modes, double lam_tol,
                      double vel_tol, std::vector<std::string>& reasons) const {
  reasons.assign(n_units_, "");
  for (std::size_t i = 0; i < pieces_.size(); ++i) {
    const Piece& p = pieces_[i];
    const Index u0 = unit_start_[i], r0 = p.start;
    if (p.kind == Kind::contact) {
      const int m = modes[u0];
      if (m == separated) {
        if (c[r0 + 2] < -vel_tol) reasons[u0] = kApproaching;
      } else if (lam[r0 + 2] < -lam_tol) {
        reasons[u0] = kNegativeNormal;
      } else if (m == sticking && std::hypot(lam[r0], lam[r0 + 1]) > p.mu * lam[r0 + 2] + lam_tol) {
        reasons[u0] = kOutsideCone;
      } else if (m == sliding && !(lam[r0] * c[r0] + lam[r0 + 1] * c[r0 + 1] < 0.0)) {
        reasons[u0] = kContactNotOpposed;
      }
    } else if (p.kind == Kind::friction) {
      for (Index r = 0; r < p.size; ++r) {
        const double l = lam[r0 + r], cr = c[r0 + r];
        if (modes[u0 + r] == stuck && std::abs(l) > p.bound[r] + lam_tol) reasons[u0 + r] = kBeyondFriction;
        else if (modes[u0 + r] == slipping && !(cr * l < 0.0)) reasons[u0 + r] = kJointNotOpposed;
      }
    } else {
      for (Index r = 0; r < p.size; ++r) {
        if (modes[u0 + r] == active && lam[r0 + r] < -lam_tol) reasons[u0 + r] = kNegativeLimit;
        else if (modes[u0 + r] == inactive && c[r0 + r] < -vel_tol) reasons[u0 + r] = kCrossed;
      }
    }
  }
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
    std::vector<std::pair<double, int>> found;
    for (std::size_t i = 0; i < pieces_.size(); ++i) {
      const Piece& p = pieces_[i];
      if (p.kind == Kind::contact && modes[unit_start_[i]] == sliding)
        found.push_back({std::hypot(c_pgs[p.start], c_pgs[p.start + 1]), static_cast<int>(i)});
    }
    std::sort(found.begin(), found.end());
    for (auto& [speed, i] : found) {
      std::vector<int> child = modes;
      child[unit_start_[i]] = sticking;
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
    if (!solve_modes(cfg, g, lam_pgs, current, lam, c, sel, why)) {
      if (first_reason.empty()) first_reason = why;
      stuck_children(current);
      continue;
    }
    double misfit = 0.0;
    for (Index r : sel.V) misfit = std::max(misfit, std::abs(c[r]));
    if (!sel.V.empty() && misfit > vel_tol) {
      if (first_reason.empty()) first_reason = "velocity rows that cannot all be held";
      // releases (fastest first), then a sticking contact sliding, then a sliding one sticking
      std::vector<std::pair<double, int>> found;
      for (std::size_t i = 0; i < pieces_.size(); ++i) {
        const Piece& p = pieces_[i];
        const Index u0 = unit_start_[i];
        if (p.kind == Kind::contact && current[u0] != separated && c[p.start + 2] > vel_tol) {
          found.push_back({c[p.start + 2], static_cast<int>(i)});
        } else if (p.kind == Kind::limit) {
          double largest = -std::numeric_limits<double>::infinity();
          for (Index r = 0; r < p.size; ++r)
            if (current[u0 + r] == active) largest = std::max(largest, c[p.start + r]);
          if (largest > vel_tol) found.push_back({largest, static_cast<int>(i)});
        }
      }
      std::sort(found.rbegin(), found.rend());
      for (auto& [speed, i] : found) {
        std::vector<int> child = current;
        const Piece& p = pieces_[i];
        const Index u0 = unit_start_[i];
        if (p.kind == Kind::contact) {
          child[u0] = separated;
        } else {
          for (Index r = 0; r < p.size; ++r)
            if (current[u0 + r] == active && c[p.start + r] > vel_tol) child[u0 + r] = inactive;
        }
        queue.push_back(child);
      }
      for (std::size_t i = 0; i < pieces_.size(); ++i) {
        if (pieces_[i].kind == Kind::contact && current[unit_start_[i]] == sticking) {
          std::vector<int> child = current;
          child[unit_start_[i]] = sliding;
          queue.push_back(child);
        }
      }
      stuck_children(current);
      continue;
    }
    std::vector<std::string> reasons;
    violations(lam, c, current, lam_tol, vel_tol, reasons);
    std::vector<std::pair<Index, std::vector<int>>> violated;
    std::set<std::string> distinct;
    for (Index uidx = 0; uidx < n_units_; ++uidx) {
      if (reasons[uidx].empty()) continue;
      distinct.insert(reasons[uidx]);
      std::vector<int> alts = repairs(reasons[uidx]);
      if (!alts.empty()) violated.push_back({uidx, alts});
    }
    if (distinct.empty()) {
      sol.lam = lam;
      sol.modes = current;
      sol.selection = sel;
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
      for (auto& [uidx, alts] : violated) child[uidx] = alts[0];
      queue.push_back(child);
    }
    for (auto& [uidx, alts] : violated) {
      for (int alt : alts) {
        std::vector<int> child = current;
        child[uidx] = alt;
        queue.push_back(child);
      }
    }
    stuck_children(current);
  }
  sol.polished = false;
  sol.fallback = first_reason.empty() ? "no consistent modes found" : first_reason;
}

}  // namespace rs_ocp

// The NCP step: the model, its constraint pieces, configuration and the PGS solve (see step.hpp; the reference is
// src/rs_ocp/dynamics/pinocchio_step.py). The mode system that polishes the impulses is in mode_system.cpp.
#include "step.hpp"
#include "algorithms.hpp"

#include <algorithm>
#include <cmath>
#include <stdexcept>


namespace rs_ocp {

namespace pin = pinocchio;


Step::Step(const std::string& model_text, const MatrixXd& B, double dt, double baumgarte, double max_recovery_speed,
           double tol, int max_iter, bool warm_previous, int verify_every)
    : B_(B), dt_(dt), baumgarte_(baumgarte), max_recovery_speed_(max_recovery_speed) {
  model_ = model_from_text(model_text);
  data_ = pin::Data(model_);
  if (B_.rows() != model_.nv) throw std::invalid_argument("actuation must have nv rows");
  euclidean_ = model_.nq == model_.nv;
  configure_solver(tol, max_iter, warm_previous, verify_every);
}

void Step::configure_solver(double tol, int max_iter, bool warm_previous, int verify_every) {
  tol_ = tol;
  max_iter_ = max_iter;
  verify_every_ = verify_every;
  warm_previous_ = warm_previous;
  const auto set = [tol](auto& settings) {
    settings.absolute_feasibility_tol = settings.relative_feasibility_tol = tol;
    settings.absolute_complementarity_tol = settings.relative_complementarity_tol = tol;
    settings.solve_ncp = true;
  };
  set(settings_);
  set(admm_settings_);
}

void Step::bind(std::shared_ptr<Constraint> piece) {
  piece->start = nc_;
  unit_start_.push_back(n_units_);
  nc_ += piece->size;
  n_units_ += piece->units();
  cmodels_.push_back(piece->model(model_));
  cdatas_.push_back(cmodels_.back().createData());
  kinematic_rows_ = kinematic_rows_ || piece->moves_with_configuration();
  last_impulses_ = zero_impulses_ = VectorXd::Zero(nc_);
  pieces_.push_back(std::move(piece));
}

void Step::add_contact(int joint_id, int frame_id, const Eigen::Matrix4d& placement, double mu,
                       double ground_height) {
  bind(std::make_shared<PointContact>(joint_id, frame_id, pin::SE3(placement), mu, ground_height));
}

void Step::add_friction(const std::vector<int>& joints, const VectorXd& levels) {
  bind(std::make_shared<JointFriction>(joints, levels, dt_));
}

void Step::add_limits(const std::vector<int>& joints) { bind(std::make_shared<JointLimit>(model_, joints)); }

VectorXd Step::integrate(const VectorXd& x, const VectorXd& dx) const {
  const int nq = model_.nq, nv = model_.nv;
  VectorXd out(nq + nv);
  out.head(nq) = algorithms::integrate(model_, x.head(nq), dx.head(nv));
  out.tail(nv) = x.tail(nv) + dx.tail(nv);
  return out;
}

VectorXd Step::difference(const VectorXd& x0, const VectorXd& x1) const {
  return algorithms::state_difference(model_, x0, x1);
}

// -- shared per-configuration work ----------------------------------------------------------------------------
void Step::configure(const VectorXd& x, Configuration& cfg) {
  const int nq = model_.nq, nv = model_.nv;
  cfg.q = x.head(nq);
  cfg.v = x.tail(nv);
  if (nc_ == 0) {   // smooth dynamics: the step is ABA, its derivatives ABA's (M^-1 comes with them)
    cfg.J.resize(0, nv);
    cfg.G.resize(0, 0);
    cfg.b.resize(0);
    cfg.db_dgap.resize(0);
    return;
  }
  cfg.bases.clear();
  algorithms::crba_world(model_, data_, cfg.q);
  MatrixXd mass = data_.M;
  mass.triangularView<Eigen::StrictlyLower>() = mass.transpose().triangularView<Eigen::StrictlyLower>();
  cfg.minv = mass.inverse();
  cfg.nle = algorithms::non_linear_effects(model_, data_, cfg.q, cfg.v);
  VectorXd gap;
  constraints_at(cfg.q, cfg.J, gap);
  cfg.minv_jt.noalias() = cfg.minv * cfg.J.transpose();
  cfg.minv_b.noalias() = cfg.minv * B_;
  cfg.G.noalias() = cfg.J * cfg.minv_jt;
  cfg.G = 0.5 * (cfg.G + cfg.G.transpose()).eval();
  // a row the model cannot move gets the largest diagonal for PGS (see NCPDynamics.configuration)
  cfg.G_solver = cfg.G;
  const double scale = std::max(0.0, cfg.G.diagonal().maxCoeff());
  for (Index i = 0; i < nc_; ++i)
    if (cfg.G(i, i) <= 1e-12 * std::max(1.0, scale)) cfg.G_solver(i, i) = std::max(scale, 1.0);
  // gap law: b = y down to -h, then -h + h tanh((y + h) / h), h = max_speed / 2
  const double h = 0.5 * max_recovery_speed_, k = baumgarte_ / dt_;
  cfg.b.resize(nc_);
  cfg.db_dgap.resize(nc_);
  for (Index i = 0; i < nc_; ++i) {
    const double y = k * gap[i];
    if (y < -h) {
      const double t = std::tanh((y + h) / h);
      cfg.b[i] = -h + h * t;
      cfg.db_dgap[i] = k * (1.0 - t * t);
    } else {
      cfg.b[i] = y;
      cfg.db_dgap[i] = k;
    }
  }
}

// -- the step ---------------------------------------------------------------------------------------------------
void Step::solve(const Configuration& cfg, const VectorXd& u, Solution& sol) {
  const int nq = model_.nq, nv = model_.nv;
  ModeWork& w = modes_work_;   // buffers kept between samples
  VectorXd& v_free = w.v_free;
  w.tau.noalias() = B_ * u;
  if (nc_) {
    w.tau -= cfg.nle;
    v_free.noalias() = dt_ * (cfg.minv * w.tau);
    v_free += cfg.v;
  } else {
    v_free = cfg.v + dt_ * algorithms::aba(model_, data_, cfg.q, cfg.v, w.tau);
  }
  sol.modes.clear();
  sol.polished = true;
  sol.factorized = false;
  sol.fallback.clear();
  sol.selection.clear();
  sol.x_next.resize(nq + nv);
  if (nc_ == 0) {
    sol.lam.resize(0);
    sol.c.resize(0);
    sol.converged = true;
    sol.iterations = 0;
    sol.v_next = v_free;
  } else {
    VectorXd& g = w.g;
    g.noalias() = cfg.J * v_free;
    g += cfg.b;
    contact_impulses(cfg, g, sol);
    ++counts_.steps;
    counts_.at_cap += sol.iterations >= max_iter_;
    counts_.fallbacks += !sol.polished;
    if (sol.lam.allFinite()) last_impulses_ = sol.lam;
    sol.v_next.noalias() = cfg.minv_jt * sol.lam;
    sol.v_next += v_free;
  }
  sol.x_next.head(nq) = algorithms::integrate(model_, cfg.q, dt_ * sol.v_next);
  sol.x_next.tail(nv) = sol.v_next;
  if (nc_) {
    sol.c.noalias() = cfg.J * sol.v_next;
    sol.c += cfg.b;
  }
}

// PGS in rounds of verify_every_ iterations (one round to the cap when 0): after a round that ends short of the
// tolerance, the exact solution at the modes of PGS's current impulses is tried (one mode system, a mode set
// once; after round kSearchRound, once, the whole search of the polish, then ADMM's polish where admm_polish:
// a step it makes exact ends there rather than at PGS's cap); if it satisfies every condition of the
// NCP, it is the step's solution and PGS stops there, else PGS goes on from where it stopped (the iterates of one
// uninterrupted run, to rounding). At the tolerance or the cap, the whole polish; a stop at the tolerance whose
// impulses contradict their own modes is not taken (see below).
void Step::contact_impulses(const Configuration& cfg, const VectorXd& g, Solution& sol) {
  ModeWork& w = modes_work_;
  sol.iterations = 0;
  int checks = 0;
  w.tried.clear();
  const VectorXd* guess = warm_previous_ ? &last_impulses_ : &zero_impulses_;
  bool admm_tried = false;
  while (true) {
    const int left = max_iter_ - sol.iterations;
    int iterations = 0;
    sol.converged = pgs(cfg.G_solver, g, *guess, verify_every_ > 0 ? std::min(verify_every_, left) : left, sol.lam,
                        iterations);
    sol.iterations += iterations;
    if (!sol.lam.allFinite()) return;
    w.c.noalias() = cfg.G * sol.lam;
    w.c += g;
    identify(sol.lam, w.c, sol.modes);
    if (sol.converged && contradicted(sol.lam, w.c, sol.modes)) {
      // Pinocchio's PGS tests each block's conditions as it updates it, so a later block of the sweep that stops
      // can leave an earlier one violated. The polish's search from there, as at convergence; where it finds no
      // exact modes, PGS goes on (that sweep counted: each such restart is progress towards the cap)
      if (polish(cfg, g, sol)) return;
      sol.polished = true;
      sol.fallback.clear();
      sol.converged = false;
      guess = &sol.lam;
      if (++sol.iterations >= max_iter_) break;
      continue;
    }
    if (sol.converged || sol.iterations >= max_iter_ || iterations == 0) break;
    const bool search = ++checks == kSearchRound;
    if (search || sol.modes != w.tried) {   // a mode set that failed fails again: tried once
      w.tried = sol.modes;
      if (polish(cfg, g, sol, search ? kMaxModeSystems : 1)) return;
      sol.polished = true;
      sol.fallback.clear();
    }
    if (search && admm_polish) {   // ADMM's rescue here rather than after PGS's run to the cap
      admm_tried = true;
      if (polish_from_admm(cfg, g, sol)) return;   // else sol is as it was, and PGS goes on
    }
    guess = &sol.lam;
  }
  // ADMM from zero impulses is deterministic: where its polish failed at kSearchRound it fails again
  if (!polish(cfg, g, sol) && admm_polish && !admm_tried) polish_from_admm(cfg, g, sol);
}

// ADMM converges where PGS stalls on some of these steps (sliding feet at the stick/slip boundary), and the modes
// of its impulses can be exact where PGS's are not; ADMM runs from zero impulses (from PGS's it found exact modes
// on 4 of 16 such quadrotor steps, from zero on 12), at most max_iter_ iterations (not counted in
// sol.iterations, which stay PGS's). Where its modes are not exact either, sol is left as it was.
bool Step::polish_from_admm(const Configuration& cfg, const VectorXd& g, Solution& sol) {
  ModeWork& w = modes_work_;
  int iterations = 0;
  admm(cfg.G_solver, g, zero_impulses_, max_iter_, w.lam_admm, iterations);
  if (!w.lam_admm.allFinite()) return false;
  w.lam_kept = sol.lam;
  w.modes_kept = sol.modes;
  w.fallback_kept = sol.fallback;
  const bool polished_kept = sol.polished;
  sol.lam = w.lam_admm;
  w.c.noalias() = cfg.G * sol.lam;
  w.c += g;
  identify(sol.lam, w.c, sol.modes);
  sol.polished = true;
  sol.fallback.clear();
  if (polish(cfg, g, sol)) return true;
  sol.lam = w.lam_kept;   // sol as it was (the polish's selection stays cleared, as after any failed polish)
  sol.modes = w.modes_kept;
  sol.fallback = w.fallback_kept;
  sol.polished = polished_kept;
  return false;
}

}  // namespace rs_ocp

// Jacobians of the NCP step by implicit differentiation of its mode system (reference:
// src/rs_ocp/dynamics/derivatives.py and mode_system.impulse_derivatives).
#include "step.hpp"
#include "algorithms.hpp"

#include <algorithm>


namespace rs_ocp {

namespace pin = pinocchio;

void Step::impulse_loads(const MatrixXd& J, const VectorXd& w, double scale, Loads& loads) {
  loads.fext.assign(model_.njoints, pin::Force::Zero());
  loads.joints.resize(model_.njoints);
  for (JointForces& joint : loads.joints) joint.used = false;
  for (const auto& piece : pieces_) piece->add_loads(model_, data_, J, w, scale, loads);
}

void Step::add_turning(const Loads& loads, MatrixXd& out) {
  Eigen::Matrix<double, 6, Eigen::Dynamic>& dforce = work_.dforce;
  dforce.resize(6, model_.nv);
  for (const JointForces& joint : loads.joints) {
    if (!joint.used) continue;
    dforce.topRows(3).noalias() = joint.f_cross * joint.jac.bottomRows(3);
    dforce.bottomRows(3).noalias() = joint.pf_cross * joint.jac.bottomRows(3);
    out.noalias() += joint.jac.transpose() * dforce;
  }
}

// d (J(q) velocity) / dq (nc, nv) at fixed velocity: the contacts' world-axes point velocities; with position
// (nc: a row's index among the free rows, -1 for a fixed row), a piece whose rows are all fixed is skipped
void Step::velocity_dq(const VectorXd& q, const VectorXd& velocity, MatrixXd& out,
                       const std::vector<Index>* position) {
  const int nv = model_.nv;
  out.setZero(nc_, nv);
  if (!kinematic_rows_) return;
  work_.zero.setZero(nv);
  algorithms::forward_kinematics_derivatives(model_, data_, q, velocity, work_.zero);
  work_.joint_velocities.reset(model_.njoints);
  for (const auto& piece : pieces_) {
    if (position && std::all_of(position->begin() + piece->start, position->begin() + piece->start + piece->size,
                                [](Index j) { return j < 0; }))
      continue;
    piece->velocity_dq(model_, data_, work_.joint_velocities, out);
  }
}

// d (J(q)^T w) / dq (nv, nv) at fixed w (nc): world-fixed contact forces (joint rows have a constant J)
void Step::force_dq(const Configuration& cfg, const VectorXd& w, MatrixXd& out) {
  const int nv = model_.nv;
  out.setZero(nv, nv);
  if (!kinematic_rows_) return;
  const VectorXd& zero = work_.zero;
  work_.zero.setZero(nv);
  algorithms::joint_jacobians(model_, data_, cfg.q);
  Loads& loads = work_.held_loads;
  loads.tau.setZero(nv);
  impulse_loads(cfg.J, w, 1.0, loads);
  add_turning(loads, out);
  algorithms::rnea_derivatives(model_, data_, cfg.q, zero, zero, loads.fext);
  out -= data_.dtau_dq;
  algorithms::rnea_derivatives(model_, data_, cfg.q, zero, zero);
  out += data_.dtau_dq;
}

void Step::fixed_impulse_slope(const Configuration& cfg, const VectorXd& u, const VectorXd& lam, MatrixXd& A) {
  const int nv = model_.nv, nu = static_cast<int>(B_.cols());
  DerivativeWork& w = work_;   // buffers kept between calls: the sizes repeat, so nothing is allocated again
  Loads& loads = w.loads;   // the impulses as forces: contacts' on their joints, the joint pieces' generalized
  loads.tau.noalias() = B_ * u;
  if (kinematic_rows_) algorithms::joint_jacobians(model_, data_, cfg.q);
  impulse_loads(cfg.J, lam, dt_, loads);
  algorithms::aba_derivatives(model_, data_, cfg.q, cfg.v, loads.tau, loads.fext);
  if (nc_ == 0) {   // no configuration was prepared: M^-1 from ABA's derivatives (upper triangle)
    w.minv = data_.Minv;
    w.minv.triangularView<Eigen::StrictlyLower>() = w.minv.transpose().triangularView<Eigen::StrictlyLower>();
  }
  const MatrixXd& minv = nc_ ? cfg.minv : w.minv;
  A.resize(nv, 2 * nv + nu);
  A.leftCols(nv) = data_.ddq_dq;
  if (kinematic_rows_) {   // the force is fixed in the world: its local expression turns with the joint
    w.turning.setZero(nv, nv);
    add_turning(loads, w.turning);
    A.leftCols(nv).noalias() += minv * w.turning;
  }
  A.leftCols(nv) *= dt_;
  A.middleCols(nv, nv) = dt_ * data_.ddq_dv;
  A.middleCols(nv, nv).diagonal().array() += 1.0;
  if (nc_) A.rightCols(nu) = dt_ * cfg.minv_b;
  else A.rightCols(nu).noalias() = dt_ * minv * B_;
}

void Step::constraint_velocity_slope(const Configuration& cfg, const Solution& sol, const Rows& rw,
                                     const MatrixXd& A, bool free_rows_only, MatrixXd& C) {
  const Index nv = model_.nv, ntheta = A.cols();
  DerivativeWork& w = work_;
  if (free_rows_only) {
    const Index n = static_cast<Index>(rw.free.size());
    w.J_free.resize(n, nv);
    for (Index j = 0; j < n; ++j) w.J_free.row(j) = cfg.J.row(rw.free[j]);
    w.C_free.noalias() = w.J_free * A;
    C.setZero(nc_, ntheta);
    for (Index j = 0; j < n; ++j) C.row(rw.free[j]) = w.C_free.row(j);
  } else {
    C.noalias() = cfg.J * A;
  }
  for (const auto& piece : pieces_) piece->add_gap_slope(cfg.J, cfg.db_dgap, C);   // the gap law's slope
  velocity_dq(cfg.q, sol.v_next, w.vdq, free_rows_only ? &rw.position : nullptr);
  C.leftCols(nv) += w.vdq;
}

void Step::unpolished_impulse_slope(const Configuration& cfg, const Rows& rw, const OwnEquations& own,
                                    const MatrixXd& C, MatrixXd& dlam) {
  MatrixXd& R = work_.R;
  R.setZero(nc_, C.cols());
  MatrixXd H = MatrixXd::Zero(nc_, nc_);
  for (Index r : rw.V) {
    H.row(r) = cfg.G.row(r);
    R.row(r) = C.row(r);
  }
  for (Index r : rw.fixed) H(r, r) = 1.0;
  for (std::size_t i = 0; i < own.rows.size(); ++i) {
    H.row(own.rows[i]) = own.H.row(i);
    R.row(own.rows[i]) = own.R.row(i);
  }
  dlam = -H.completeOrthogonalDecomposition().solve(R);
}

void Step::mode_system_slope(const Configuration& cfg, const Solution& sol, const Rows& rw, const OwnEquations& own,
                             const MatrixXd& C, MatrixXd& R) {
  const Index nv = model_.nv, ntheta = C.cols();
  const VectorXd& lam = sol.lam;
  DerivativeWork& w = work_;
  const Selection& sel = sol.selection;
  const Index k = static_cast<Index>(rw.V.size()), r = sel.B().cols(), n = static_cast<Index>(rw.free.size());
  R.setZero(n, ntheta);   // the rows of the mode system on the free impulses (the fixed ones do not move)
  w.CV.resize(k, ntheta);
  w.misfit.resize(k);
  for (Index i = 0; i < k; ++i) {
    w.CV.row(i) = C.row(rw.V[i]);
    w.misfit[i] = sol.c[rw.V[i]];
  }
  R.topRows(r).noalias() = sel.B().transpose() * w.CV;
  if (r && k && w.misfit.cwiseAbs().maxCoeff() > 1e-13) {   // B^T c_V = diag(s)^-1 Wt J_V^T c_V
    w.held.setZero(nc_);
    for (Index i = 0; i < k; ++i) w.held[rw.V[i]] = w.misfit[i];
    force_dq(cfg, w.held, w.fdq);
    R.topLeftCorner(r, nv).noalias() += sel.s().cwiseInverse().asDiagonal() * sel.Wt() * w.fdq;
  }
  if (sel.coupled) {   // N turns with q: N^T d lambda_V = N^T d(J_V xi) / dq dq, xi = J_V^+ lambda_V
    w.lamV.resize(k);
    for (Index i = 0; i < k; ++i) w.lamV[i] = lam[rw.V[i]];
    // xi = J_V^+ lambda_V from the selection's SVD of J_V (the minimum-norm solution, as the reference's lstsq)
    w.BtlamV.noalias() = sel.B().transpose() * w.lamV;
    w.xi.noalias() = sel.Wt().transpose() * (sel.s().cwiseInverse().asDiagonal() * w.BtlamV);
    velocity_dq(cfg.q, w.xi, w.vxi, &rw.position);   // only the velocity rows are read
    w.vxiV.resize(k, nv);
    for (Index i = 0; i < k; ++i) w.vxiV.row(i) = w.vxi.row(rw.V[i]);
    R.block(r, 0, k - r, nv).noalias() = -sel.N().transpose() * w.vxiV;
  }
  R.bottomRows(own.R.rows()) = own.R;
}

void Step::polished_impulse_slope(const Configuration& cfg, const Solution& sol, const Rows& rw,
                                  const OwnEquations& own, const MatrixXd& C, bool impulses, MatrixXd& dv_next,
                                  MatrixXd& dlam) {
  const Index nv = model_.nv, ntheta = C.cols(), n = static_cast<Index>(rw.free.size());
  DerivativeWork& w = work_;
  MatrixXd& R = w.R;
  mode_system_slope(cfg, sol, rw, own, C, R);
  const Eigen::PartialPivLU<MatrixXd>* lu = &sol.lu;   // the step's, where its mode system was linear
  if (!sol.factorized) {
    system(sol.selection, rw, cfg.G, own, w.sys);
    w.lu.compute(w.sys);
    lu = &w.lu;
  }
  if (!impulses) {   // d v+ = M^-1 J_F^T d lambda_F = -(S^-T J_F M^-1)^T R: nv right-hand sides, not ntheta
    w.minv_jt_free.resize(nv, n);
    for (Index j = 0; j < n; ++j) w.minv_jt_free.col(j) = cfg.minv_jt.col(rw.free[j]);
    w.adjoint = lu->transpose().solve(w.minv_jt_free.transpose());
    dv_next.noalias() -= w.adjoint.transpose() * R;
    dlam.resize(0, ntheta);
  } else {
    w.adjoint = lu->solve(R);
    dlam.setZero(nc_, ntheta);
    for (Index j = 0; j < n; ++j) dlam.row(rw.free[j]) = -w.adjoint.row(j);
  }
}

void Step::state_jacobians(const Configuration& cfg, const Solution& sol, const MatrixXd& dv_next, Derivatives& d) {
  const int nv = model_.nv, nu = static_cast<int>(B_.cols());
  DerivativeWork& w = work_;
  w.jq.setZero(nv, nv);   // dIntegrate writes joint blocks only
  w.jv.setZero(nv, nv);
  w.step = dt_ * sol.v_next;
  algorithms::d_integrate(model_, cfg.q, w.step, w.jq, pin::ARG0);
  algorithms::d_integrate(model_, cfg.q, w.step, w.jv, pin::ARG1);
  d.fx.resize(2 * nv, 2 * nv);
  d.fu.resize(2 * nv, nu);
  d.fx.bottomRows(nv) = dv_next.leftCols(2 * nv);
  d.fu.bottomRows(nv) = dv_next.rightCols(nu);
  d.fx.topRows(nv).noalias() = dt_ * w.jv * d.fx.bottomRows(nv);   // q+ = integrate(q, dt v+)
  d.fx.topLeftCorner(nv, nv) += w.jq;
  d.fu.topRows(nv).noalias() = dt_ * w.jv * d.fu.bottomRows(nv);
}

void Step::derivatives(const Configuration& cfg, const VectorXd& u, const Solution& sol, Derivatives& d,
                       bool impulses) {
  const Index ntheta = 2 * model_.nv + B_.cols();
  DerivativeWork& w = work_;
  fixed_impulse_slope(cfg, u, sol.lam, w.A);   // d v+ / d(q, v, u) at fixed impulses (nv, ntheta)
  MatrixXd& dv_next = w.dv_next;
  dv_next = w.A;
  if (nc_) {
    Rows& rw = w.rows;
    rows(sol.lam, sol.modes, rw);
    // d c / d theta at fixed impulses (nc, ntheta); for v+ alone only the free rows enter the mode system
    // (a fixed impulse does not move), so the others are left zero and their contacts' derivatives skipped
    constraint_velocity_slope(cfg, sol, rw, w.A, sol.polished && !impulses, w.C);
    // the mode system (mode_system.impulse_derivatives)
    own_equations(rw, sol.lam, sol.c, cfg.G, &w.C, sol.modes, w.own);
    if (!sol.polished) {   // PGS's impulses kept: the least-squares solution of the unselected system
      unpolished_impulse_slope(cfg, rw, w.own, w.C, d.dlam);
    } else {
      polished_impulse_slope(cfg, sol, rw, w.own, w.C, impulses, dv_next, d.dlam);
    }
    if (d.dlam.rows()) dv_next.noalias() += cfg.minv_jt * d.dlam;
    if (impulses) d.dc = cfg.G * d.dlam + w.C;
  } else {
    d.dlam.resize(0, ntheta);
    if (impulses) d.dc.resize(0, ntheta);
  }
  state_jacobians(cfg, sol, dv_next, d);
}

}  // namespace rs_ocp

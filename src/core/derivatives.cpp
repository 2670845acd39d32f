// Jacobians of the NCP step by implicit differentiation of its mode system (reference:
// src/rs_ocp/dynamics/derivatives.py and mode_system.impulse_derivatives).
#include "step.hpp"
#include "algorithms.hpp"

#include <algorithm>


namespace rs_ocp {

namespace pin = pinocchio;

namespace {
Eigen::Matrix3d skew(const Eigen::Vector3d& w) {
  Eigen::Matrix3d s;
  s << 0.0, -w[2], w[1], w[2], 0.0, -w[0], -w[1], w[0], 0.0;
  return s;
}
}  // namespace

// d (J(q) velocity) / dq (nc, nv) at fixed velocity: the contacts' world-axes point velocities
void Step::velocity_dq(const VectorXd& q, const VectorXd& velocity, MatrixXd& out) {
  const int nv = model_.nv;
  out.setZero(nc_, nv);
  if (!has_contacts_) return;
  algorithms::forward_kinematics_derivatives(model_, data_, q, velocity, VectorXd::Zero(nv));
  algorithms::update_frame_placements(model_, data_);
  pin::Data::Matrix6x dv_dq(6, nv), dv_dv(6, nv), jac(6, nv);
  for (const Piece& p : pieces_) {
    if (p.kind != Kind::contact) continue;
    dv_dq.setZero();
    dv_dv.setZero();
    jac.setZero();
    algorithms::frame_velocity_derivatives(model_, data_, p.frame_id, pin::LOCAL, dv_dq, dv_dv);
    const Eigen::Vector3d v_local = algorithms::frame_velocity(model_, data_, p.frame_id, pin::LOCAL).linear();
    algorithms::frame_jacobian(model_, data_, p.frame_id, pin::LOCAL, jac);
    out.middleRows(p.start, 3) =
        data_.oMf[p.frame_id].rotation() * (dv_dq.topRows(3) - skew(v_local) * jac.bottomRows(3));
  }
}

// d (J(q)^T w) / dq (nv, nv) at fixed w (nc): world-fixed contact forces (joint rows have a constant J)
void Step::force_dq(const VectorXd& q, const VectorXd& w, MatrixXd& out) {
  const int nv = model_.nv;
  out.setZero(nv, nv);
  if (!has_contacts_) return;
  const VectorXd zero = VectorXd::Zero(nv);
  algorithms::joint_jacobians(model_, data_, q);
  algorithms::Forces fext(model_.njoints, pin::Force::Zero());
  pin::Data::Matrix6x jac(6, nv);
  for (const Piece& p : pieces_) {
    if (p.kind != Kind::contact) continue;
    const Eigen::Vector3d f_local = data_.oMi[p.joint_id].rotation().transpose() * w.segment<3>(p.start);
    const Eigen::Vector3d p_local = p.placement.translation();
    fext[p.joint_id] += pin::Force(f_local, p_local.cross(f_local));
    jac.setZero();
    algorithms::joint_jacobian(model_, data_, p.joint_id, pin::LOCAL, jac);
    Eigen::Matrix<double, 6, Eigen::Dynamic> dforce(6, nv);
    dforce.topRows(3) = skew(f_local) * jac.bottomRows(3);
    dforce.bottomRows(3) = skew(p_local) * dforce.topRows(3);
    out += jac.transpose() * dforce;
  }
  algorithms::rnea_derivatives(model_, data_, q, zero, zero, fext);
  MatrixXd with_forces = data_.dtau_dq;
  algorithms::rnea_derivatives(model_, data_, q, zero, zero);
  out += data_.dtau_dq - with_forces;
}

void Step::derivatives(const Configuration& cfg, const VectorXd& u, const Solution& sol, Derivatives& d,
                       bool impulses) {
  const int nv = model_.nv, nu = static_cast<int>(B_.cols());
  const Index ntheta = 2 * nv + nu;
  const VectorXd& q = cfg.q;
  const VectorXd& lam = sol.lam;
  DerivativeWork& w = work_;   // buffers kept between calls: the sizes repeat, so nothing is allocated again
  w.tau.noalias() = B_ * u;
  w.fext.assign(model_.njoints, pin::Force::Zero());
  w.terms.resize(std::count_if(pieces_.begin(), pieces_.end(), [](const Piece& p) { return p.kind == Kind::contact; }));
  if (has_contacts_) algorithms::joint_jacobians(model_, data_, q);
  std::size_t n_terms = 0;
  for (const Piece& p : pieces_) {
    if (p.kind == Kind::contact) {
      ContactTerm& t = w.terms[n_terms++];
      t.f_local = data_.oMi[p.joint_id].rotation().transpose() * (lam.segment<3>(p.start) / dt_);
      t.p_local = p.placement.translation();
      w.fext[p.joint_id] += pin::Force(t.f_local, skew(t.p_local) * t.f_local);
      t.jac.setZero(6, nv);
      algorithms::joint_jacobian(model_, data_, p.joint_id, pin::LOCAL, t.jac);
    } else {
      w.tau += cfg.J.middleRows(p.start, p.size).transpose() * lam.segment(p.start, p.size) / dt_;
    }
  }
  algorithms::aba_derivatives(model_, data_, q, cfg.v, w.tau, w.fext);
  if (nc_ == 0) {   // no configuration was prepared: M^-1 from ABA's derivatives (upper triangle)
    w.minv = data_.Minv;
    w.minv.triangularView<Eigen::StrictlyLower>() = w.minv.transpose().triangularView<Eigen::StrictlyLower>();
  }
  const MatrixXd& minv = nc_ ? cfg.minv : w.minv;
  MatrixXd& A = w.A;   // d v+ / d(q, v, u) at fixed impulses (nv, ntheta)
  A.resize(nv, ntheta);
  A.leftCols(nv) = data_.ddq_dq;
  if (has_contacts_) {   // the force is fixed in the world: its local expression turns with the joint
    w.turning.setZero(nv, nv);   // sum over the contacts of J_i^T d(f_local)/dq
    w.dforce.resize(6, nv);
    for (const ContactTerm& t : w.terms) {
      w.dforce.topRows(3) = skew(t.f_local) * t.jac.bottomRows(3);
      w.dforce.bottomRows(3) = skew(t.p_local) * w.dforce.topRows(3);
      w.turning.noalias() += t.jac.transpose() * w.dforce;
    }
    A.leftCols(nv).noalias() += minv * w.turning;
  }
  A.leftCols(nv) *= dt_;
  A.middleCols(nv, nv) = dt_ * data_.ddq_dv;
  A.middleCols(nv, nv).diagonal().array() += 1.0;
  if (nc_) A.rightCols(nu) = dt_ * cfg.minv_b;
  else A.rightCols(nu).noalias() = dt_ * minv * B_;

  MatrixXd& dv_next = w.dv_next;
  dv_next = A;
  if (nc_) {
    MatrixXd& C = w.C;   // d c / d theta at fixed impulses (nc, ntheta)
    C.noalias() = cfg.J * A;
    for (const Piece& p : pieces_) {   // the gap's slope: d gap / dq are the normal / limit rows of J
      if (p.kind == Kind::contact)
        C.block(p.start + 2, 0, 1, nv) += cfg.db_dgap[p.start + 2] * cfg.J.row(p.start + 2);
      else if (p.kind == Kind::limit)
        C.block(p.start, 0, p.size, nv) += cfg.db_dgap.segment(p.start, p.size).asDiagonal() *
                                           cfg.J.middleRows(p.start, p.size);
    }
    velocity_dq(q, sol.v_next, w.vdq);
    C.leftCols(nv) += w.vdq;

    // the mode system (mode_system.impulse_derivatives)
    Rows rw = rows(lam, sol.modes);
    Own own = own_equations(rw, lam, sol.c, cfg.G, &C, sol.modes);
    MatrixXd& R = w.R;
    R.setZero(nc_, ntheta);
    const Index k = static_cast<Index>(rw.V.size());
    if (!sol.polished) {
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
      d.dlam = -H.completeOrthogonalDecomposition().solve(R);
    } else {
      const Selection& sel = sol.selection;
      const Index r = sel.B().cols();
      w.CV.resize(k, ntheta);
      w.misfit.resize(k);
      for (Index i = 0; i < k; ++i) {
        w.CV.row(i) = C.row(rw.V[i]);
        w.misfit[i] = sol.c[rw.V[i]];
      }
      R.topRows(r).noalias() = sel.B().transpose() * w.CV;
      if (r && k && w.misfit.cwiseAbs().maxCoeff() > 1e-13) {   // B^T c_V = diag(s)^-1 Wt J_V^T c_V
        VectorXd held = VectorXd::Zero(nc_);
        for (Index i = 0; i < k; ++i) held[rw.V[i]] = w.misfit[i];
        MatrixXd fdq;
        force_dq(q, held, fdq);
        R.topLeftCorner(r, nv) += sel.s().cwiseInverse().asDiagonal() * sel.Wt() * fdq;
      }
      if (sel.coupled) {   // N turns with q: N^T d lambda_V = N^T d(J_V xi) / dq dq, xi = J_V^+ lambda_V
        VectorXd lamV(k);
        for (Index i = 0; i < k; ++i) lamV[i] = lam[rw.V[i]];
        // xi = J_V^+ lambda_V from the selection's SVD of J_V (the minimum-norm solution, as the reference's lstsq)
        const VectorXd xi = sel.Wt().transpose() * (sel.s().cwiseInverse().asDiagonal() * (sel.B().transpose() * lamV));
        velocity_dq(q, xi, w.vxi);
        w.vxiV.resize(k, nv);
        for (Index i = 0; i < k; ++i) w.vxiV.row(i) = w.vxi.row(rw.V[i]);
        R.block(r, 0, k - r, nv).noalias() = -sel.N().transpose() * w.vxiV;
      }
      R.bottomRows(own.R.rows()) = own.R;
      system(sel, rw, cfg.G, own, w.sys);
      w.lu.compute(w.sys);
      if (!impulses) {   // d v+ = M^-1 J^T d lambda = -(S^-T J M^-1)^T R: nv right-hand sides instead of ntheta
        w.adjoint = w.lu.transpose().solve(cfg.minv_jt.transpose());
        dv_next.noalias() -= w.adjoint.transpose() * R;
        d.dlam.resize(0, ntheta);
      } else {
        d.dlam = w.lu.solve(R);
        d.dlam = -d.dlam;
      }
    }
    if (d.dlam.rows()) dv_next.noalias() += cfg.minv_jt * d.dlam;
    if (impulses) d.dc = cfg.G * d.dlam + C;
  } else {
    d.dlam.resize(0, ntheta);
    if (impulses) d.dc.resize(0, ntheta);
  }

  w.jq.setZero(nv, nv);   // dIntegrate writes joint blocks only
  w.jv.setZero(nv, nv);
  w.step = dt_ * sol.v_next;
  algorithms::d_integrate(model_, q, w.step, w.jq, pin::ARG0);
  algorithms::d_integrate(model_, q, w.step, w.jv, pin::ARG1);
  d.fx.resize(2 * nv, 2 * nv);
  d.fu.resize(2 * nv, nu);
  d.fx.bottomRows(nv) = dv_next.leftCols(2 * nv);
  d.fu.bottomRows(nv) = dv_next.rightCols(nu);
  d.fx.topRows(nv).noalias() = dt_ * w.jv * d.fx.bottomRows(nv);   // q+ = integrate(q, dt v+)
  d.fx.topLeftCorner(nv, nv) += w.jq;
  d.fu.topRows(nv).noalias() = dt_ * w.jv * d.fu.bottomRows(nv);
}

}  // namespace rs_ocp

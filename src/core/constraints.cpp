// The constraint pieces (see constraints.hpp; the reference is src/rs_ocp/dynamics/constraints.py).
#include "constraints.hpp"
#include "algorithms.hpp"

#include <cmath>

namespace rs_ocp {

namespace pin = pinocchio;

namespace {
double sign(double x) { return (x > 0) - (x < 0); }
}  // namespace

const char* message(Violation v) {
  switch (v) {
    case Violation::approaching: return "separated contact approaching the ground";
    case Violation::negative_normal: return "negative normal impulse";
    case Violation::outside_cone: return "sticking impulse outside the friction cone";
    case Violation::contact_not_opposed: return "sliding contact not slipping against its friction";
    case Violation::beyond_friction: return "stuck impulse beyond the friction level";
    case Violation::joint_not_opposed: return "slipping joint not slipping against its friction";
    case Violation::negative_limit: return "negative limit impulse";
    case Violation::crossed: return "inactive limit being crossed";
    case Violation::none: break;
  }
  return "";
}

// -- PointContact -----------------------------------------------------------------------------------------------
PointContact::PointContact(int joint_id, int frame_id, const pin::SE3& placement, double mu, double ground_height)
    : joint_id_(joint_id), frame_id_(frame_id), placement_(placement), mu_(mu), ground_height_(ground_height) {
  size = 3;
}

pin::ConstraintModel PointContact::model(const pin::Model& model) const {
  pin::PointContactConstraintModel cm(model, 0, pin::SE3::Identity(), joint_id_, placement_);
  cm.setFriction(mu_);
  return pin::ConstraintModel(cm);
}

void PointContact::gaps(const pin::Data& data, const pin::ConstraintData& cdata, VectorXd& gap) const {
  (void)cdata;
  gap[start + 2] = data.oMf[frame_id_].translation()[2] - ground_height_;
}

void PointContact::identify(const VectorXd& lam, const VectorXd& c, double lam_tol, double vel_tol,
                            int* modes) const {
  const double ln = lam[start + 2], lt = std::hypot(lam[start], lam[start + 1]);
  if (ln <= lam_tol) modes[0] = separated;
  else if (lt < mu_ * ln - lam_tol) modes[0] = sticking;   // inside the cone: it sticks
  else modes[0] = std::hypot(c[start], c[start + 1]) > vel_tol ? sliding : sticking;
}

bool PointContact::row_types(const VectorXd& lam_ref, const int* modes, RowTypes& out) const {
  (void)lam_ref;
  const Index x = start, y = start + 1, n = start + 2;
  if (modes[0] == separated) {
    out.fixed[x] = out.fixed[y] = out.fixed[n] = 1;
    return false;
  }
  if (modes[0] == sticking) {
    out.velocity[x] = out.velocity[y] = out.velocity[n] = 1;
    return false;
  }
  out.velocity[n] = 1;
  if (mu_ == 0.0) {   // frictionless: lambda_T = 0
    out.fixed[x] = out.fixed[y] = 1;
    return false;
  }
  return true;
}

Index PointContact::own_equation_count(const int* modes) const { return modes[0] == sliding && mu_ != 0.0 ? 2 : 0; }

// On the cone's boundary, against the slip: |lambda_T| - mu lambda_N = 0 and c_T x lambda_T = 0
void PointContact::own_equations(const VectorXd& lam, const VectorXd& c, const MatrixXd& G, const MatrixXd* C,
                                 Index k, OwnEquations& out) const {
  const Index x = start, y = start + 1, n = start + 2;
  const double norm = std::hypot(lam[x], lam[y]);
  out.rows.push_back(x);
  out.rows.push_back(y);
  out.F[k] = norm - mu_ * lam[n];
  out.F[k + 1] = c[x] * lam[y] - c[y] * lam[x];
  out.H(k, x) = lam[x] / norm;
  out.H(k, y) = lam[y] / norm;
  out.H(k, n) = -mu_;
  out.H.row(k + 1) = lam[y] * G.row(x) - lam[x] * G.row(y);
  out.H(k + 1, x) -= c[y];
  out.H(k + 1, y) += c[x];
  if (C) out.R.row(k + 1) = lam[y] * C->row(x) - lam[x] * C->row(y);
}

void PointContact::violations(const VectorXd& lam, const VectorXd& c, const int* modes, double lam_tol,
                              double vel_tol, Violation* reasons) const {
  const Index x = start, y = start + 1, n = start + 2;
  reasons[0] = Violation::none;
  if (modes[0] == separated) {
    if (c[n] < -vel_tol) reasons[0] = Violation::approaching;
  } else if (lam[n] < -lam_tol) {
    reasons[0] = Violation::negative_normal;
  } else if (modes[0] == sticking && std::hypot(lam[x], lam[y]) > mu_ * lam[n] + lam_tol) {
    reasons[0] = Violation::outside_cone;
  } else if (modes[0] == sliding && !(std::hypot(c[x], c[y]) > vel_tol && lam[x] * c[x] + lam[y] * c[y] < 0.0)) {
    reasons[0] = Violation::contact_not_opposed;   // no slip (identify's sticking), or friction not against it
  }
}

bool PointContact::against_slip(const VectorXd& lam, const VectorXd& c, const int* modes, double vel_tol,
                                VectorXd& turned) const {
  const Index x = start, y = start + 1, n = start + 2;
  const double speed = std::hypot(c[x], c[y]);
  if (modes[0] != sliding || mu_ == 0.0 || !(lam[n] > 0.0) || !(speed > vel_tol) || lam[x] * c[x] + lam[y] * c[y] < 0.0)
    return false;
  turned[x] = -mu_ * lam[n] * c[x] / speed;
  turned[y] = -mu_ * lam[n] * c[y] / speed;
  turned[n] = lam[n];
  return true;
}

std::vector<int> PointContact::repairs(Violation reason) const {
  if (reason == Violation::approaching) return {sticking, sliding};
  if (reason == Violation::negative_normal) return {separated};
  if (reason == Violation::outside_cone) return {sliding};
  if (reason == Violation::contact_not_opposed) return {sticking};
  return {};
}

bool PointContact::sliding_speed(const VectorXd& c, const int* modes, double& speed) const {
  if (modes[0] != sliding) return false;
  speed = std::hypot(c[start], c[start + 1]);
  return true;
}

bool PointContact::slip(int* modes) const {
  if (modes[0] != sticking) return false;
  modes[0] = sliding;
  return true;
}

bool PointContact::release_speed(const VectorXd& c, const int* modes, double vel_tol, double& speed) const {
  if (modes[0] == separated || !(c[start + 2] > vel_tol)) return false;
  speed = c[start + 2];
  return true;
}

void PointContact::release(const VectorXd& c, double vel_tol, int* modes) const {
  (void)c, (void)vel_tol;
  modes[0] = separated;
}

void PointContact::add_loads(const pin::Model& model, const pin::Data& data, const MatrixXd& J, const VectorXd& w,
                             double scale, Loads& loads) const {
  (void)J;
  JointForces& joint = loads.joints[joint_id_];
  if (!joint.used) {
    joint.jac.setZero(6, model.nv);
    algorithms::joint_jacobian(model, data, joint_id_, pin::LOCAL, joint.jac);
    joint.f_cross.setZero();
    joint.pf_cross.setZero();
    joint.used = true;
  }
  const Eigen::Vector3d f_local = data.oMi[joint_id_].rotation().transpose() * (w.segment<3>(start) / scale);
  const Eigen::Vector3d p_local = placement_.translation();
  const Eigen::Matrix3d f_cross = skew(f_local);
  loads.fext[joint_id_] += pin::Force(f_local, p_local.cross(f_local));
  joint.f_cross += f_cross;
  joint.pf_cross.noalias() += skew(p_local) * f_cross;
}

void PointContact::add_gap_slope(const MatrixXd& J, const VectorXd& db_dgap, MatrixXd& C) const {
  C.block(start + 2, 0, 1, J.cols()) += db_dgap[start + 2] * J.row(start + 2);   // d gap / dq: the normal row
}

// d (R_j v_p) / dq (3, nv): the world-axes velocity of the point p (joint frame) of joint j,
// v_p = v_j + w_j x p in the joint's axes, differentiated there and rotated (R(q + dq) = R exp([J_w dq]x)):
// R (d v_j / dq - [p]x d w_j / dq - [v_p]x J_w) = R dv_j/dq - [R p]x R dw_j/dq - [R v_p]x R J_w, the joint's
// terms shared by the contacts on it
void PointContact::velocity_dq(const pin::Model& model, pin::Data& data, JointVelocities& joints,
                               MatrixXd& out) const {
  JointVelocities::Joint& j = joints.joints[joint_id_];
  const Eigen::Matrix3d& R = data.oMi[joint_id_].rotation();
  if (!j.ready) {
    j.dv_dq.setZero(6, model.nv);
    j.dv_dv.setZero(6, model.nv);
    j.jac.setZero(6, model.nv);
    algorithms::joint_velocity_derivatives(model, data, joint_id_, pin::LOCAL, j.dv_dq, j.dv_dv);
    algorithms::joint_jacobian(model, data, joint_id_, pin::LOCAL, j.jac);
    j.linear_dq.noalias() = R * j.dv_dq.topRows(3);
    j.angular_dq.noalias() = R * j.dv_dq.bottomRows(3);
    j.angular_jac.noalias() = R * j.jac.bottomRows(3);
    j.ready = true;
  }
  const Eigen::Vector3d p = placement_.translation();
  const pin::Motion& v = data.v[joint_id_];
  const Eigen::Vector3d Rp = R * p, Rv_p = R * (v.linear() + v.angular().cross(p));
  auto rows = out.middleRows(start, 3);
  rows = j.linear_dq;
  rows.noalias() -= skew(Rp) * j.angular_dq;
  rows.noalias() -= skew(Rv_p) * j.angular_jac;
}

// -- JointPiece -------------------------------------------------------------------------------------------------
void JointPiece::add_loads(const pin::Model& model, const pin::Data& data, const MatrixXd& J, const VectorXd& w,
                           double scale, Loads& loads) const {
  (void)model, (void)data;
  loads.tau += J.middleRows(start, size).transpose() * w.segment(start, size) / scale;
}

// -- JointFriction ----------------------------------------------------------------------------------------------
JointFriction::JointFriction(const std::vector<int>& joints, const VectorXd& levels, double dt)
    : joints_(joints), levels_(levels), bound_(dt * levels), dt_(dt) {
  size = levels.size();
}

pin::ConstraintModel JointFriction::model(const pin::Model& model) const {
  std::vector<pin::JointIndex> ids(joints_.begin(), joints_.end());
  pin::JointFrictionConstraintModel cm(model, ids, -levels_, levels_);
  cm.setTimeStep(dt_);
  return pin::ConstraintModel(cm);
}

// inside the box it is stuck whatever residual velocity the solver left; on its edge, moving, it slides
void JointFriction::identify(const VectorXd& lam, const VectorXd& c, double lam_tol, double vel_tol,
                             int* modes) const {
  for (Index r = 0; r < size; ++r)
    modes[r] = std::abs(lam[start + r]) >= bound_[r] - lam_tol && std::abs(c[start + r]) > vel_tol ? slipping : stuck;
}

// a sliding row is on the edge of the box the solver's impulse chose: lambda = F dt sign(lambda)
bool JointFriction::row_types(const VectorXd& lam_ref, const int* modes, RowTypes& out) const {
  for (Index r = 0; r < size; ++r) {
    if (modes[r] == stuck) {
      out.velocity[start + r] = 1;
    } else {
      out.fixed[start + r] = 1;
      out.target[start + r] = bound_[r] * sign(lam_ref[start + r]);
    }
  }
  return false;
}

void JointFriction::violations(const VectorXd& lam, const VectorXd& c, const int* modes, double lam_tol,
                               double vel_tol, Violation* reasons) const {
  for (Index r = 0; r < size; ++r) {
    const double l = lam[start + r], cr = c[start + r];
    reasons[r] = Violation::none;
    if (modes[r] == stuck && std::abs(l) > bound_[r] + lam_tol) reasons[r] = Violation::beyond_friction;
    else if (modes[r] == slipping && !(std::abs(cr) > vel_tol && cr * l < 0.0))
      reasons[r] = Violation::joint_not_opposed;
  }
}

std::vector<int> JointFriction::repairs(Violation reason) const {
  if (reason == Violation::beyond_friction) return {slipping};
  if (reason == Violation::joint_not_opposed) return {stuck};
  return {};
}

// -- JointLimit -------------------------------------------------------------------------------------------------
JointLimit::JointLimit(const pin::Model& model, const std::vector<int>& joints) : joints_(joints) {
  std::vector<pin::JointIndex> ids(joints_.begin(), joints_.end());
  pin::JointLimitConstraintModel cm(model, ids);
  size = cm.lowerResidualSize() + cm.upperResidualSize();
}

pin::ConstraintModel JointLimit::model(const pin::Model& model) const {
  std::vector<pin::JointIndex> ids(joints_.begin(), joints_.end());
  return pin::ConstraintModel(pin::JointLimitConstraintModel(model, ids));
}

void JointLimit::gaps(const pin::Data& data, const pin::ConstraintData& cdata, VectorXd& gap) const {
  (void)data;
  const auto& cd = boost::get<pin::JointLimitConstraintData>(cdata.toVariant());
  gap.segment(start, size) = cd.constraint_residual.head(size);
}

void JointLimit::identify(const VectorXd& lam, const VectorXd& c, double lam_tol, double vel_tol, int* modes) const {
  (void)c, (void)vel_tol;
  for (Index r = 0; r < size; ++r) modes[r] = lam[start + r] > lam_tol ? active : inactive;
}

bool JointLimit::row_types(const VectorXd& lam_ref, const int* modes, RowTypes& out) const {
  (void)lam_ref;
  for (Index r = 0; r < size; ++r) (modes[r] == active ? out.velocity : out.fixed)[start + r] = 1;   // target 0
  return false;
}

void JointLimit::violations(const VectorXd& lam, const VectorXd& c, const int* modes, double lam_tol,
                            double vel_tol, Violation* reasons) const {
  for (Index r = 0; r < size; ++r) {
    reasons[r] = Violation::none;
    if (modes[r] == active && lam[start + r] < -lam_tol) reasons[r] = Violation::negative_limit;
    else if (modes[r] == inactive && c[start + r] < -vel_tol) reasons[r] = Violation::crossed;
  }
}

std::vector<int> JointLimit::repairs(Violation reason) const {
  if (reason == Violation::negative_limit) return {inactive};
  if (reason == Violation::crossed) return {active};
  return {};
}

bool JointLimit::release_speed(const VectorXd& c, const int* modes, double vel_tol, double& speed) const {
  bool any = false;
  for (Index r = 0; r < size; ++r) {
    if (modes[r] != active) continue;
    speed = any ? std::max(speed, c[start + r]) : c[start + r];
    any = true;
  }
  return any && speed > vel_tol;
}

void JointLimit::release(const VectorXd& c, double vel_tol, int* modes) const {
  for (Index r = 0; r < size; ++r)
    if (modes[r] == active && c[start + r] > vel_tol) modes[r] = inactive;
}

void JointLimit::add_gap_slope(const MatrixXd& J, const VectorXd& db_dgap, MatrixXd& C) const {
  C.block(start, 0, size, J.cols()) += db_dgap.segment(start, size).asDiagonal() * J.middleRows(start, size);
}

}  // namespace rs_ocp

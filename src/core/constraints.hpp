// The constraint kinds of the compiled step as typed pieces, the twins of src/rs_ocp/dynamics/constraints.py:
// each owns its rows of the impulse vector lambda, the Pinocchio constraint model behind them, their gaps,
// their modes, their mode equations, the moves the mode search may make on them, and their terms in the
// step's Jacobian. The step (step.hpp) and its mode system know no kind: a new kind is one class here.
//
// Rows, in the order of the pieces: a PointContact has 3 (tangential x, y and normal z, in world axes), a
// JointFriction one per degree of freedom of its joints, a JointLimit one per lower and one per upper limit.
// A mode unit is a contact, or one row of a joint piece; `modes` below points at the piece's first unit.
// Vectors lam, c (nc) and matrices J (nc, nv), C (nc, ntheta) are the step's full ones: a piece reads and
// writes its own rows, start .. start + size.
#pragma once

#include <vector>

#include <Eigen/Dense>
#include <pinocchio/multibody/model.hpp>
#include <pinocchio/multibody/data.hpp>
#include <pinocchio/constraints.hpp>

namespace rs_ocp {

using Eigen::Index;
using Eigen::MatrixXd;
using Eigen::VectorXd;

// The cross-product matrix [w]x (3, 3) of w (3)
inline Eigen::Matrix3d skew(const Eigen::Vector3d& w) {
  Eigen::Matrix3d s;
  s << 0.0, -w[2], w[1], w[2], 0.0, -w[0], -w[1], w[0], 0.0;
  return s;
}

// Modes, one per unit: the names and order of rs_ocp.dynamics.modes.Mode (the binding passes the numbers)
enum Mode : int { separated = 0, sticking = 1, sliding = 2,   // contacts
                  stuck = 3, slipping = 4,                    // joint friction
                  inactive = 5, active = 6 };                 // joint limits

// Why a solution contradicts a unit's mode: the names of rs_ocp.dynamics.modes.Violation; message() is its value
enum class Violation : int { none = 0, approaching, negative_normal, outside_cone, contact_not_opposed,
                             beyond_friction, joint_not_opposed, negative_limit, crossed };
const char* message(Violation v);

// The row types of one mode set, per row of lambda (nc): a velocity row holds c_r = 0; a fixed row
// lambda_r = target_r; any other row has an equation of its piece (Constraint::own_equations)
struct RowTypes {
  std::vector<char> velocity, fixed;
  std::vector<double> target;
};

// The own equations F(lambda) = 0 of the mode system: their rows, residuals F, dF/dlambda H (n, nc) and
// dF/dtheta at fixed lambda R (n, ntheta), R only when C is given
struct OwnEquations {
  std::vector<Index> rows;
  VectorXd F;
  MatrixXd H, R;
};

// The contacts' forces on one joint, fixed in the world (their local expressions turn with the joint): its local
// Jacobian jac (6, nv) and the sums over its contacts of [f]x and [p]x [f]x (f, p: a force and its point in the
// joint's frame), with which d (sum_i J_i^T f_i) / dq = jac^T [sum [f]x; sum [p]x [f]x] jac_angular
struct JointForces {
  bool used = false;
  pinocchio::Data::Matrix6x jac;
  Eigen::Matrix3d f_cross, pf_cross;
};

// The impulses w / scale as the loads of the dynamics: generalized forces tau (nv), forces on the joints
// fext (one per joint, local frame) and, per joint, its contacts' terms
struct Loads {
  VectorXd tau;
  std::vector<pinocchio::Force> fext;
  std::vector<JointForces> joints;   // one per joint
};

// The joints' velocity derivatives at the velocity of one Step::velocity_dq, computed once per joint for all
// the contacts on it: per joint, from d v_j / dq (6, nv) of its local spatial velocity and its local Jacobian
// J (6, nv), in world axes (R: the joint's rotation): R d v_lin / dq, R d w / dq and R J_w (3, nv) each
struct JointVelocities {
  struct Joint {
    bool ready = false;
    pinocchio::Data::Matrix6x dv_dq, dv_dv, jac;
    Eigen::Matrix<double, 3, Eigen::Dynamic> linear_dq, angular_dq, angular_jac;
  };
  std::vector<Joint> joints;
  void reset(std::size_t njoints) {
    joints.resize(njoints);
    for (Joint& j : joints) j.ready = false;
  }
};

class Constraint {
 public:
  Index start = 0, size = 0;
  virtual ~Constraint() = default;
  virtual Index units() const { return size; }
  // the Pinocchio constraint model of these rows (its data is created by the step)
  virtual pinocchio::ConstraintModel model(const pinocchio::Model& model) const = 0;
  // whether the rows' Jacobian depends on q (then the step computes the kinematics it needs)
  virtual bool moves_with_configuration() const { return false; }
  // the signed gap per row into gap (nc, zero where a piece has none) (data holds the frame placements)
  virtual void gaps(const pinocchio::Data& data, const pinocchio::ConstraintData& cdata, VectorXd& gap) const {
    (void)data, (void)cdata, (void)gap;
  }

  // -- modes ---------------------------------------------------------------------------------------------------
  virtual void identify(const VectorXd& lam, const VectorXd& c, double lam_tol, double vel_tol,
                        int* modes) const = 0;
  // the row types at these modes (lam_ref: the impulses whose signs choose a sliding row's side); true when
  // some row has an equation of its own
  virtual bool row_types(const VectorXd& lam_ref, const int* modes, RowTypes& out) const = 0;
  virtual Index own_equation_count(const int* modes) const { (void)modes; return 0; }
  // its own equations into out's rows k .. k + own_equation_count (out sized by the caller, zeroed)
  virtual void own_equations(const VectorXd& lam, const VectorXd& c, const MatrixXd& G, const MatrixXd* C,
                             Index k, OwnEquations& out) const {
    (void)lam, (void)c, (void)G, (void)C, (void)k, (void)out;
  }
  // the row whose null-space coefficient couples the mode system to the slip direction (a sliding contact's
  // normal row), or -1
  virtual Index sliding_normal_row(const int* modes) const { (void)modes; return -1; }
  // where (lam, c) has a sliding unit's friction along its slip (faster than vel_tol): its impulses turned
  // against the slip into start's rows (nc), true; else false and start untouched
  virtual bool against_slip(const VectorXd& lam, const VectorXd& c, const int* modes, double vel_tol,
                            VectorXd& start) const {
    (void)lam, (void)c, (void)modes, (void)vel_tol, (void)start;
    return false;
  }
  // per unit, why the solution (lam, c) contradicts its mode, or nullptr
  virtual void violations(const VectorXd& lam, const VectorXd& c, const int* modes, double lam_tol, double vel_tol,
                          Violation* reasons) const = 0;
  // the modes a unit with that violation may take instead
  virtual std::vector<int> repairs(Violation reason) const = 0;

  // -- the moves of the mode search (mode_system.polish) -------------------------------------------------------
  // a unit that slides, and its tangential speed under c: true and speed set; then stick() makes it stick
  virtual bool sliding_speed(const VectorXd& c, const int* modes, double& speed) const {
    (void)c, (void)modes, (void)speed;
    return false;
  }
  virtual void stick(int* modes) const { (void)modes; }
  // a unit that sticks and may slide instead: slip() makes it slide and returns true
  virtual bool slip(int* modes) const { (void)modes; return false; }
  // held velocity rows that move away (faster than vel_tol): true and the fastest speed; release() lets go
  virtual bool release_speed(const VectorXd& c, const int* modes, double vel_tol, double& speed) const {
    (void)c, (void)modes, (void)vel_tol, (void)speed;
    return false;
  }
  virtual void release(const VectorXd& c, double vel_tol, int* modes) const { (void)c, (void)vel_tol, (void)modes; }

  // -- the step's Jacobian ------------------------------------------------------------------------------------
  // the impulses w / scale of these rows as loads (data holds the joint placements and Jacobians; J the step's)
  virtual void add_loads(const pinocchio::Model& model, const pinocchio::Data& data, const MatrixXd& J,
                         const VectorXd& w, double scale, Loads& loads) const = 0;
  // C's rows += d b / d gap * d gap / dq (b: the gap law's drift, db_dgap (nc))
  virtual void add_gap_slope(const MatrixXd& J, const VectorXd& db_dgap, MatrixXd& C) const {
    (void)J, (void)db_dgap, (void)C;
  }
  // out's rows (nc, nv) = d (J(q) v) / dq at fixed v, from the forward kinematics derivatives held in data
  // (computed at that v); nothing where J does not depend on q. joints: what the pieces share per joint
  virtual void velocity_dq(const pinocchio::Model& model, pinocchio::Data& data, JointVelocities& joints,
                           MatrixXd& out) const {
    (void)model, (void)data, (void)joints, (void)out;
  }
};

// A point of a body against the ground plane z = ground_height, Coulomb friction mu: rows (t_x, t_y, n)
class PointContact final : public Constraint {
 public:
  PointContact(int joint_id, int frame_id, const pinocchio::SE3& placement, double mu, double ground_height);
  Index units() const override { return 1; }
  pinocchio::ConstraintModel model(const pinocchio::Model& model) const override;
  bool moves_with_configuration() const override { return true; }
  void gaps(const pinocchio::Data& data, const pinocchio::ConstraintData& cdata, VectorXd& gap) const override;
  void identify(const VectorXd& lam, const VectorXd& c, double lam_tol, double vel_tol, int* modes) const override;
  bool row_types(const VectorXd& lam_ref, const int* modes, RowTypes& out) const override;
  Index own_equation_count(const int* modes) const override;
  void own_equations(const VectorXd& lam, const VectorXd& c, const MatrixXd& G, const MatrixXd* C, Index k,
                     OwnEquations& out) const override;
  Index sliding_normal_row(const int* modes) const override { return modes[0] == sliding ? start + 2 : -1; }
  bool against_slip(const VectorXd& lam, const VectorXd& c, const int* modes, double vel_tol,
                    VectorXd& start) const override;
  void violations(const VectorXd& lam, const VectorXd& c, const int* modes, double lam_tol, double vel_tol,
                  Violation* reasons) const override;
  std::vector<int> repairs(Violation reason) const override;
  bool sliding_speed(const VectorXd& c, const int* modes, double& speed) const override;
  void stick(int* modes) const override { modes[0] = sticking; }
  bool slip(int* modes) const override;
  bool release_speed(const VectorXd& c, const int* modes, double vel_tol, double& speed) const override;
  void release(const VectorXd& c, double vel_tol, int* modes) const override;
  void add_loads(const pinocchio::Model& model, const pinocchio::Data& data, const MatrixXd& J, const VectorXd& w,
                 double scale, Loads& loads) const override;
  void add_gap_slope(const MatrixXd& J, const VectorXd& db_dgap, MatrixXd& C) const override;
  void velocity_dq(const pinocchio::Model& model, pinocchio::Data& data, JointVelocities& joints,
                   MatrixXd& out) const override;

 private:
  int joint_id_, frame_id_;
  pinocchio::SE3 placement_;
  double mu_, ground_height_;
};

// A piece on joints, whose units are its rows and whose rows of J are constant: its impulses act as the
// generalized forces J^T lambda / dt
class JointPiece : public Constraint {
 public:
  void add_loads(const pinocchio::Model& model, const pinocchio::Data& data, const MatrixXd& J, const VectorXd& w,
                 double scale, Loads& loads) const override;
};

// Joint dry friction F (one value per dof, [N] or [N m]) on a set of joints: |lambda_r| <= F_r dt
class JointFriction final : public JointPiece {
 public:
  JointFriction(const std::vector<int>& joints, const VectorXd& levels, double dt);
  pinocchio::ConstraintModel model(const pinocchio::Model& model) const override;
  void identify(const VectorXd& lam, const VectorXd& c, double lam_tol, double vel_tol, int* modes) const override;
  bool row_types(const VectorXd& lam_ref, const int* modes, RowTypes& out) const override;
  void violations(const VectorXd& lam, const VectorXd& c, const int* modes, double lam_tol, double vel_tol,
                  Violation* reasons) const override;
  std::vector<int> repairs(Violation reason) const override;

 private:
  std::vector<int> joints_;
  VectorXd levels_, bound_;   // bound = dt F
  double dt_;
};

// Position limits (lower, upper) of one-dof joints: one row per lower and per upper limit, lambda >= 0
class JointLimit final : public JointPiece {
 public:
  JointLimit(const pinocchio::Model& model, const std::vector<int>& joints);
  pinocchio::ConstraintModel model(const pinocchio::Model& model) const override;
  void gaps(const pinocchio::Data& data, const pinocchio::ConstraintData& cdata, VectorXd& gap) const override;
  void identify(const VectorXd& lam, const VectorXd& c, double lam_tol, double vel_tol, int* modes) const override;
  bool row_types(const VectorXd& lam_ref, const int* modes, RowTypes& out) const override;
  void violations(const VectorXd& lam, const VectorXd& c, const int* modes, double lam_tol, double vel_tol,
                  Violation* reasons) const override;
  std::vector<int> repairs(Violation reason) const override;
  bool release_speed(const VectorXd& c, const int* modes, double vel_tol, double& speed) const override;
  void release(const VectorXd& c, double vel_tol, int* modes) const override;
  void add_gap_slope(const MatrixXd& J, const VectorXd& db_dgap, MatrixXd& C) const override;

 private:
  std::vector<int> joints_;
};

}  // namespace rs_ocp

// See algorithms.hpp: each call below matches one of the wheel's `extern template` instantiations exactly.
#include "algorithms.hpp"

#include <pinocchio/algorithm/aba.hpp>
#include <pinocchio/algorithm/aba-derivatives.hpp>
#include <pinocchio/algorithm/crba.hpp>
#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/jacobian.hpp>
#include <pinocchio/algorithm/joint-configuration.hpp>
#include <pinocchio/algorithm/kinematics.hpp>
#include <pinocchio/algorithm/kinematics-derivatives.hpp>
#include <pinocchio/algorithm/rnea.hpp>
#include <pinocchio/algorithm/rnea-derivatives.hpp>

namespace rs_ocp::algorithms {

namespace pin = pinocchio;

const MatrixXd& crba_world(const Model& model, Data& data, ConstVector q) {
  return pin::crba(model, data, q, pin::Convention::WORLD);
}

const VectorXd& non_linear_effects(const Model& model, Data& data, ConstVector q, ConstVector v) {
  return pin::nonLinearEffects(model, data, q, v);
}

const VectorXd& aba(const Model& model, Data& data, ConstVector q, ConstVector v, ConstVector tau) {
  return pin::aba(model, data, q, v, tau);
}

void aba_derivatives(const Model& model, Data& data, ConstVector q, ConstVector v, ConstVector tau,
                     const Forces& fext) {
  pin::computeABADerivatives(model, data, q, v, tau, fext);
}

void rnea_derivatives(const Model& model, Data& data, ConstVector q, ConstVector v, ConstVector a) {
  pin::computeRNEADerivatives(model, data, q, v, a);
}

void rnea_derivatives(const Model& model, Data& data, ConstVector q, ConstVector v, ConstVector a,
                      const Forces& fext) {
  pin::computeRNEADerivatives(model, data, q, v, a, fext);
}

void forward_kinematics(const Model& model, Data& data, ConstVector q) { pin::forwardKinematics(model, data, q); }

void frames_forward_kinematics(const Model& model, Data& data, const VectorXd& q) {
  pin::framesForwardKinematics(model, data, q);
}

const pin::SE3& update_frame_placement(const Model& model, Data& data, pin::FrameIndex frame) {
  return pin::updateFramePlacement(model, data, frame);
}

void forward_kinematics_derivatives(const Model& model, Data& data, ConstVector q, ConstVector v, ConstVector a) {
  pin::computeForwardKinematicsDerivatives(model, data, q, v, a);
}

void joint_jacobians(const Model& model, Data& data, ConstVector q) { pin::computeJointJacobians(model, data, q); }

void joint_jacobian(const Model& model, const Data& data, pin::JointIndex joint, pin::ReferenceFrame frame,
                    Matrix6x& out) {
  pin::getJointJacobian(model, data, joint, frame, Eigen::Ref<Matrix6x>(out));
}

void frame_jacobian(const Model& model, Data& data, const VectorXd& q, pin::FrameIndex frame,
                    pin::ReferenceFrame reference, Matrix6x& out) {
  pin::computeFrameJacobian(model, data, q, frame, reference, out);
}

void joint_velocity_derivatives(const Model& model, const Data& data, pin::JointIndex joint,
                                pin::ReferenceFrame reference, Matrix6x& dv_dq, Matrix6x& dv_dv) {
  pin::getJointVelocityDerivatives(model, data, joint, reference, dv_dq, dv_dv);
}

VectorXd integrate(const Model& model, const VectorXd& q, const VectorXd& v) { return pin::integrate(model, q, v); }

VectorXd state_difference(const Model& model, const VectorXd& x0, const VectorXd& x1) {
  const int nq = model.nq, nv = model.nv;
  VectorXd out(2 * nv);
  const VectorXd q0 = x0.head(nq), q1 = x1.head(nq);   // the types of the library's instantiation
  out.head(nv) = pin::difference(model, q0, q1);
  out.tail(nv) = x1.tail(nv) - x0.tail(nv);
  return out;
}

void d_integrate(const Model& model, const VectorXd& q, const VectorXd& v, MatrixXd& out,
                 pin::ArgumentPosition arg) {
  pin::dIntegrate(model, q, v, out, arg);
}

void d_difference(const Model& model, const VectorXd& q0, const VectorXd& q1, MatrixXd& out,
                  pin::ArgumentPosition arg) {
  pin::dDifference(model, q0, q1, out, arg);
}

}  // namespace rs_ocp::algorithms

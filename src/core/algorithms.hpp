// Pinocchio's rigid-body algorithms as the compiled core calls them: every call of an algorithm goes through
// these functions, which pass exactly the argument types that the `pin` wheel's libpinocchio_default.so has
// instantiated (the wheel builds with PINOCCHIO_ENABLE_TEMPLATE_INSTANTIATION, so its headers declare those
// instantiations `extern template`). Called with other types (a VectorXd where the library has
// Eigen::Ref<const VectorXd>, a block of x) an algorithm is compiled again, over every joint type, in each file
// that calls it: that was most of the build time (step.cpp alone took three minutes to compile).
// This header includes no algorithm header; algorithms.cpp does, and compiles no algorithm itself.
// Shapes: q (nq), v, a, tau (nv); Jacobians (6, nv) or (nv, nv) as named; frames and joints by index.
#pragma once

#include <vector>

#include <Eigen/Dense>
#include <pinocchio/multibody/model.hpp>
#include <pinocchio/multibody/data.hpp>

namespace rs_ocp::algorithms {

using Model = pinocchio::Model;
using Data = pinocchio::Data;
using Eigen::MatrixXd;
using Eigen::VectorXd;
using ConstVector = Eigen::Ref<const VectorXd>;
using Matrix6x = Data::Matrix6x;
using Forces = std::vector<pinocchio::Force>;   // one per joint, in the joint's local frame

// dynamics
const MatrixXd& crba_world(const Model& model, Data& data, ConstVector q);   // data.M, upper triangle
const VectorXd& non_linear_effects(const Model& model, Data& data, ConstVector q, ConstVector v);
const VectorXd& aba(const Model& model, Data& data, ConstVector q, ConstVector v, ConstVector tau);
// data.ddq_dq, ddq_dv, Minv (upper triangle) of ABA with external forces
void aba_derivatives(const Model& model, Data& data, ConstVector q, ConstVector v, ConstVector tau,
                     const Forces& fext);
void rnea_derivatives(const Model& model, Data& data, ConstVector q, ConstVector v, ConstVector a);   // dtau_dq..
void rnea_derivatives(const Model& model, Data& data, ConstVector q, ConstVector v, ConstVector a,
                      const Forces& fext);

// kinematics
void forward_kinematics(const Model& model, Data& data, ConstVector q);
void frames_forward_kinematics(const Model& model, Data& data, const VectorXd& q);
const pinocchio::SE3& update_frame_placement(const Model& model, Data& data, pinocchio::FrameIndex frame);
void forward_kinematics_derivatives(const Model& model, Data& data, ConstVector q, ConstVector v, ConstVector a);
void joint_jacobians(const Model& model, Data& data, ConstVector q);
void joint_jacobian(const Model& model, const Data& data, pinocchio::JointIndex joint,
                    pinocchio::ReferenceFrame frame, Matrix6x& out);   // after joint_jacobians
void frame_jacobian(const Model& model, Data& data, const VectorXd& q, pinocchio::FrameIndex frame,
                    pinocchio::ReferenceFrame reference, Matrix6x& out);
// d v_joint / dq, d v_joint / dv (6, nv) after FK derivatives
void joint_velocity_derivatives(const Model& model, const Data& data, pinocchio::JointIndex joint,
                                pinocchio::ReferenceFrame reference, Matrix6x& dv_dq, Matrix6x& dv_dv);

// configuration space
VectorXd integrate(const Model& model, const VectorXd& q, const VectorXd& v);
// x = (q, v) (nq + nv,): (difference(q0, q1), v1 - v0) (2 nv,), the tangent from x0 to x1
VectorXd state_difference(const Model& model, const VectorXd& x0, const VectorXd& x1);
void d_integrate(const Model& model, const VectorXd& q, const VectorXd& v, MatrixXd& out,
                 pinocchio::ArgumentPosition arg);
void d_difference(const Model& model, const VectorXd& q0, const VectorXd& q1, MatrixXd& out,
                  pinocchio::ArgumentPosition arg);

}  // namespace rs_ocp::algorithms

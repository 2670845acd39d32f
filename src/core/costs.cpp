#include "costs.hpp"
#include "algorithms.hpp"
#include "model_text.hpp"

#include <stdexcept>

namespace rs_ocp {

namespace pin = pinocchio;

CostModel::CostModel(const std::string& model_text, int nx, int nu) : nx_(nx), ndx_(nx), nu_(nu) {
  if (!model_text.empty()) {
    model_ = model_from_text(model_text);
    data_ = std::make_unique<pin::Data>(model_);
    ndx_ = 2 * model_.nv;
    multibody_ = model_.nq != model_.nv;   // a vector state otherwise: difference is x1 - x0
  }
}

void CostModel::add_control(double weight, const VectorXd& reference) {
  Term t;
  t.kind = 0;
  t.weight = weight;
  t.reference = reference;
  terms_.push_back(t);
}

void CostModel::add_state(const VectorXd& weights, const VectorXd& reference) {
  Term t;
  t.kind = 1;
  t.weights = weights;
  t.reference = reference;
  terms_.push_back(t);
}

void CostModel::add_frame(int frame_id, const VectorXd& target, double weight, const VectorXd& axes) {
  if (!data_) throw std::invalid_argument("a frame cost needs the model");
  Term t;
  t.kind = 2;
  t.frame_id = frame_id;
  t.target = target;
  t.weight = weight;
  t.axes = axes;
  terms_.push_back(t);
}

VectorXd CostModel::difference(const VectorXd& x0, const VectorXd& x1) const {
  return multibody_ ? algorithms::state_difference(model_, x0, x1) : VectorXd(x1 - x0);
}

double CostModel::value(const VectorXd& x, const VectorXd* u) {
  double l = 0.0;
  for (const Term& t : terms_) {
    if (t.kind == 0) {
      if (u) l += t.weight * (*u - t.reference).squaredNorm();
    } else if (t.kind == 1) {
      const VectorXd r = difference(t.reference, x);
      l += r.dot(t.weights.cwiseProduct(r));
    } else {
      algorithms::forward_kinematics(model_, *data_, x.head(model_.nq));
      const Eigen::Vector3d p = algorithms::update_frame_placement(model_, *data_, t.frame_id).translation();
      l += t.weight * t.axes.cwiseProduct(p - t.target).squaredNorm();
    }
  }
  return l;
}

void CostModel::derivatives(const VectorXd& x, const VectorXd* u, CostDerivatives& d) {
  d.l = 0.0;
  d.lx.setZero(ndx_);
  d.lu.setZero(nu_);
  d.lxx.setZero(ndx_, ndx_);
  d.luu.setZero(nu_, nu_);
  d.lux.setZero(nu_, ndx_);
  for (const Term& t : terms_) {
    if (t.kind == 0) {
      if (!u) continue;
      const VectorXd r = *u - t.reference;
      d.l += t.weight * r.squaredNorm();
      d.lu += 2.0 * t.weight * r;
      d.luu.diagonal().array() += 2.0 * t.weight;
    } else if (t.kind == 1) {
      const VectorXd r = difference(t.reference, x);
      MatrixXd jac = MatrixXd::Identity(ndx_, ndx_);
      if (multibody_) {
        const int nq = model_.nq, nv = model_.nv;
        MatrixXd jq = MatrixXd::Zero(nv, nv);
        algorithms::d_difference(model_, t.reference.head(nq), x.head(nq), jq, pin::ARG1);
        jac.topLeftCorner(nv, nv) = jq;
      }
      d.l += r.dot(t.weights.cwiseProduct(r));
      d.lx += 2.0 * jac.transpose() * t.weights.cwiseProduct(r);
      d.lxx += 2.0 * jac.transpose() * t.weights.asDiagonal() * jac;
    } else {
      const int nv = model_.nv;
      const VectorXd q = x.head(model_.nq);
      algorithms::forward_kinematics(model_, *data_, q);
      const Eigen::Vector3d p = algorithms::update_frame_placement(model_, *data_, t.frame_id).translation();
      const Eigen::Vector3d r = t.axes.cwiseProduct(p - t.target);
      pin::Data::Matrix6x J6 = pin::Data::Matrix6x::Zero(6, nv);
      algorithms::frame_jacobian(model_, *data_, q, t.frame_id, pin::LOCAL_WORLD_ALIGNED, J6);
      const MatrixXd jac = t.axes.asDiagonal() * J6.topRows(3);
      d.l += t.weight * r.squaredNorm();
      d.lx.head(nv) += 2.0 * t.weight * jac.transpose() * r;
      d.lxx.topLeftCorner(nv, nv) += 2.0 * t.weight * jac.transpose() * jac;
    }
  }
}

}  // namespace rs_ocp

// Pinocchio's constraint kernels of the step (see step.hpp): the constraint models' Jacobian and gaps at a
// configuration, and the PGS solve. In a file of their own because their templates (over Pinocchio's variant of
// constraint models) are the slowest part of the build: step.cpp and bench.cpp call them instead of
// instantiating them again.
#include "step.hpp"
#include "algorithms.hpp"

#include <pinocchio/algorithm/delassus-operator.hpp>

namespace rs_ocp {

namespace pin = pinocchio;

void Step::constraints_at(const VectorXd& q, MatrixXd& J, VectorXd& gap) {
  data_.q_in = q;
  if (kinematic_rows_) algorithms::frames_forward_kinematics(model_, data_, q);
  for (std::size_t i = 0; i < cmodels_.size(); ++i) cmodels_[i].calc(model_, data_, cdatas_[i]);
  J.setZero(nc_, model_.nv);
  pin::getConstraintsJacobian(model_, data_, cmodels_, cdatas_, J);
  gap.setZero(nc_);
  for (std::size_t i = 0; i < pieces_.size(); ++i) pieces_[i]->gaps(data_, cdatas_[i], gap);
}

bool Step::pgs(const MatrixXd& G, const VectorXd& g, const VectorXd& guess, int max_iterations, VectorXd& lam,
               int& iterations) {
  pin::DelassusOperatorDense delassus(G);
  settings_.max_iterations = static_cast<std::size_t>(max_iterations);
  result_.setConstraintImpulseGuess(guess);
  const bool converged = solver_.solve(delassus, g, cmodels_, cdatas_, settings_, result_);
  lam.resize(nc_);
  result_.retrieveConstraintImpulses(lam);
  iterations = static_cast<int>(result_.iterations);
  return converged;
}

}  // namespace rs_ocp

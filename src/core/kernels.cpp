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

namespace {

// one run of a Pinocchio NCP solver on (G, g) from `guess`, on a Delassus operator of its own (ADMM damps it):
// the impulses into lam (converged?)
template <class Solver, class Settings, class Result, class Models, class Datas>
bool solve_ncp(Solver& solver, const Settings& settings, Result& result, const MatrixXd& G, const VectorXd& g,
               const VectorXd& guess, const Models& cmodels, const Datas& cdatas, VectorXd& lam, int& iterations) {
  pin::DelassusOperatorDense delassus(G);
  result.setConstraintImpulseGuess(guess);
  const bool converged = solver.solve(delassus, g, cmodels, cdatas, settings, result);
  lam.resize(g.size());
  result.retrieveConstraintImpulses(lam);
  iterations = static_cast<int>(result.iterations);
  return converged;
}

}  // namespace

bool Step::pgs(const MatrixXd& G, const VectorXd& g, const VectorXd& guess, int max_iterations, VectorXd& lam,
               int& iterations) {
  settings_.max_iterations = static_cast<std::size_t>(max_iterations);
  return solve_ncp(solver_, settings_, result_, G, g, guess, cmodels_, cdatas_, lam, iterations);
}

bool Step::admm(const MatrixXd& G, const VectorXd& g, const VectorXd& guess, int max_iterations, VectorXd& lam,
                int& iterations) {
  pin::ADMMConstraintSolver solver(static_cast<std::size_t>(nc_));   // a fresh one: rarely run, no state kept
  pin::ADMMSolverResult result;
  admm_settings_.max_iterations = static_cast<std::size_t>(max_iterations);
  return solve_ncp(solver, admm_settings_, result, G, g, guess, cmodels_, cdatas_, lam, iterations);
}

}  // namespace rs_ocp

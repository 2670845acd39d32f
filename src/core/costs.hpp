// Costs in compiled code (reference: src/rs_ocp/costs.py): control effort w ||u - u*||^2, a state's weighted
// distance ||x (-) x*||^2_W (on the configuration manifold) and a frame's position w ||a * (p(q) - p*)||^2, and
// their sums; first derivatives and Gauss-Newton Hessians in the tangent space.
#pragma once

#include <memory>
#include <string>
#include <vector>

#include <Eigen/Dense>
#include <pinocchio/multibody/model.hpp>
#include <pinocchio/multibody/data.hpp>

namespace rs_ocp {

using Eigen::MatrixXd;
using Eigen::VectorXd;

struct CostDerivatives {
  double l = 0.0;
  VectorXd lx, lu;
  MatrixXd lxx, luu, lux;
};

class CostModel {
 public:
  // model_text: the Pinocchio model of the state (empty for a vector state of size nx)
  CostModel(const std::string& model_text, int nx, int nu);
  void add_control(double weight, const VectorXd& reference);
  void add_state(const VectorXd& weights, const VectorXd& reference);
  void add_frame(int frame_id, const VectorXd& target, double weight, const VectorXd& axes);
  // u == nullptr: the terminal node (control terms are zero)
  double value(const VectorXd& x, const VectorXd* u);
  void derivatives(const VectorXd& x, const VectorXd* u, CostDerivatives& d);
  int ndx() const { return ndx_; }
  int nu() const { return nu_; }

 private:
  struct Term {
    int kind;    // 0 control, 1 state, 2 frame
    double weight = 0.0;
    VectorXd reference, weights, target, axes;
    int frame_id = 0;
  };
  VectorXd difference(const VectorXd& x0, const VectorXd& x1) const;
  std::vector<Term> terms_;
  bool multibody_ = false;
  pinocchio::Model model_;
  std::unique_ptr<pinocchio::Data> data_;
  int nx_, ndx_, nu_;
};

}  // namespace rs_ocp

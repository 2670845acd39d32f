#pragma once
namespace rs_ocp {
// seconds per sample (best of `rounds` rounds of `number` calls) of the step, the step with its Jacobian, and
// the bare Pinocchio kernels each needs (configuration kernels shared by the M samples of a node)
struct StepTimings {
  double step = 0.0, step_and_jacobian = 0.0, kernels_step = 0.0, kernels_step_and_jacobian = 0.0;
};
}  // namespace rs_ocp

// Python bindings of the compiled core (rs_ocp._core). One call per node or per trajectory, never per sample:
// a call through nanobind costs about as much as a Pinocchio kernel.
#include <nanobind/nanobind.h>
#include <nanobind/eigen/dense.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/tuple.h>
#include <nanobind/stl/vector.h>
#include <nanobind/stl/optional.h>

#include "ddp.hpp"

namespace nb = nanobind;
using namespace rs_ocp;

namespace {

using RowRef = Eigen::Ref<const RowMatrixXd>;

struct Core {
  Step step;
  Smoother smoother;
  Configuration cfg;
  Solution sol;
  Derivatives der;
  Core(const std::string& text, const MatrixXd& B, double dt, double baumgarte, double max_recovery_speed,
       double tol, int max_iter, bool warm_previous, int verify_every)
      : step(text, B, dt, baumgarte, max_recovery_speed, tol, max_iter, warm_previous, verify_every),
        smoother(step) {}

  // the step at (x, u) into sol, with the GIL released (the state is this Core's own)
  void solve(const VectorXd& x, const VectorXd& u) {
    nb::gil_scoped_release unlocked;
    step.configure(x, cfg);
    step.solve(cfg, u, sol);
  }
  // after the Step changed: the sample loop's threads copy it again
  void changed() {
    smoother.forget();
    if (smoother.threads() > 1) smoother.set_threads(smoother.threads());
  }
};

SmoothingOptions options(double eps, bool zero_order, bool derivatives, bool stderr_) {
  SmoothingOptions opt;
  opt.eps = eps;
  opt.zero_order = zero_order;
  opt.derivatives = derivatives;
  opt.stderr_ = stderr_;
  return opt;
}

nb::tuple estimates(const Estimates& e) {
  return nb::make_tuple(e.x_next, e.fx, e.fu, e.x_stderr, e.fu_stderr);
}

}  // namespace

NB_MODULE(_core, m) {
  m.doc() = "rs_ocp's compiled core: the NCP step, its Jacobians and the smoothing sample loop (Pinocchio C++)";
  // problems kept in module globals (tests, caches) still hold steps at interpreter exit: not a leak
  nb::set_leak_warnings(false);
  nb::class_<Core>(m, "Step")
      .def(nb::init<const std::string&, const MatrixXd&, double, double, double, double, int, bool, int>(),
           nb::arg("model"), nb::arg("actuation"), nb::arg("dt"), nb::arg("baumgarte"),
           nb::arg("max_recovery_speed"), nb::arg("tol"), nb::arg("max_iter"), nb::arg("warm_previous"),
           nb::arg("verify_every"))
      .def("add_contact", [](Core& c, int joint, int frame, const Eigen::Matrix4d& placement, double mu,
                             double ground) {
        c.step.add_contact(joint, frame, placement, mu, ground);
        c.changed();
      })
      .def("add_friction", [](Core& c, const std::vector<int>& joints, const VectorXd& levels) {
        c.step.add_friction(joints, levels);
        c.changed();
      })
      .def("add_limits", [](Core& c, const std::vector<int>& joints) {
        c.step.add_limits(joints);
        c.changed();
      })
      .def("configure_solver", [](Core& c, double tol, int max_iter, bool warm_previous, int verify_every) {
        c.step.configure_solver(tol, max_iter, warm_previous, verify_every);
        c.changed();
      })
      .def("set_threads", [](Core& c, int threads) { c.smoother.set_threads(threads); }, nb::arg("threads"),
           "the threads of the smoothed sample loop (smoothed_*, ddp_forward); 1: this thread alone")
      .def_prop_ro("threads", [](const Core& c) { return c.smoother.threads(); })
      .def("contact_counts", [](const Core& c) {
        const ContactCounts n = c.smoother.contact_counts();
        return nb::make_tuple(n.steps, n.at_cap, n.fallbacks);
      }, "(steps, at_cap, fallbacks) of every contact solve of this step, on every thread (only grows)")
      .def_prop_rw("reuse_traces", [](const Core& c) { return c.smoother.reuse_traces; },
                   [](Core& c, bool on) { c.smoother.reuse_traces = on; },
                   "whether the Jacobians along the line search's last rollout reuse its solves (Smoother)")
      .def_prop_ro("nc", [](const Core& c) { return c.step.nc(); })
      .def_prop_rw("admm_polish", [](const Core& c) { return c.step.admm_polish; },
                   [](Core& c, bool on) {
                     c.step.admm_polish = on;
                     c.changed();
                   })
      .def("step", [](Core& c, const VectorXd& x, const VectorXd& u) {
        c.solve(x, u);
        return VectorXd(c.sol.x_next);
      })
      .def("linearize", [](Core& c, const VectorXd& x, const VectorXd& u) {
        c.solve(x, u);
        {
          nb::gil_scoped_release unlocked;
          c.step.derivatives(c.cfg, u, c.sol, c.der);
        }
        return nb::make_tuple(c.sol.x_next, c.der.fx, c.der.fu);
      })
      .def("step_batch", [](Core& c, const VectorXd& x, const RowRef& us) {
        nb::gil_scoped_release unlocked;
        c.step.configure(x, c.cfg);
        RowMatrixXd out(us.rows(), x.size());
        for (Index i = 0; i < us.rows(); ++i) {
          c.step.solve(c.cfg, us.row(i).transpose(), c.sol);
          out.row(i) = c.sol.x_next.transpose();
        }
        return out;
      })
      .def("linearize_batch", [](Core& c, const VectorXd& x, const RowRef& us) {
        c.step.configure(x, c.cfg);
        const Index M = us.rows(), ndx = 2 * c.step.nv(), nu = c.step.nu();
        RowMatrixXd xs(M, x.size()), fx(M * ndx, ndx), fu(M * ndx, nu);
        {
          nb::gil_scoped_release unlocked;
          for (Index i = 0; i < M; ++i) {
            const VectorXd u = us.row(i).transpose();
            c.step.solve(c.cfg, u, c.sol);
            c.step.derivatives(c.cfg, u, c.sol, c.der);
            xs.row(i) = c.sol.x_next.transpose();
            fx.middleRows(i * ndx, ndx) = c.der.fx;
            fu.middleRows(i * ndx, ndx) = c.der.fu;
          }
        }
        return nb::make_tuple(xs, fx, fu);
      })
      .def("solution", [](Core& c, const VectorXd& x, const VectorXd& u) {
        c.solve(x, u);
        const Solution& s = c.sol;
        const Selection& sel = s.selection;
        std::vector<Index> V(sel.V.begin(), sel.V.end());
        return nb::make_tuple(s.x_next, s.v_next, s.lam, s.c, s.converged, s.iterations, s.modes, s.polished,
                              s.fallback, nb::make_tuple(V, sel.B(), sel.N(), sel.coupled, sel.target));
      })
      .def("derivatives", [](Core& c, const VectorXd& x, const VectorXd& u) {
        c.solve(x, u);
        {
          nb::gil_scoped_release unlocked;
          c.step.derivatives(c.cfg, u, c.sol, c.der, true);
        }
        return nb::make_tuple(c.der.fx, c.der.fu, c.der.dlam, c.der.dc);
      })
      .def("smoothed_node", [](Core& c, const VectorXd& x, const VectorXd& u, const RowRef& Z, double eps,
                               bool zero_order, bool derivatives, bool stderr_) {
        SmoothingOptions opt = options(eps, zero_order, derivatives, stderr_);
        Estimates e;
        e.resize(1, x.size(), 2 * c.step.nv(), c.step.nu(), opt);
        {
          nb::gil_scoped_release unlocked;
          c.smoother.node(x, u, Z, opt, e, 0);
        }
        return estimates(e);
      })
      .def("smoothed_evaluate", [](Core& c, const RowRef& xs, const RowRef& us, const RowRef& Z, Index samples,
                                   double eps, bool zero_order, bool derivatives, bool stderr_) {
        Estimates e;
        {
          nb::gil_scoped_release unlocked;
          c.smoother.evaluate(xs, us, Z, samples, options(eps, zero_order, derivatives, stderr_), e);
        }
        return estimates(e);
      })
      .def("ddp_forward", [](Core& c, CostModel& running, CostModel& terminal, const VectorXd& x0,
                             const RowRef& xs_ref, const RowRef& us_ref, const RowRef& k, const RowRef& K,
                             double alpha, const RowRef& Z, Index samples, double eps, bool bounded,
                             const VectorXd& lower, const VectorXd& upper, bool with_true) {
        Policy policy;
        policy.k = k;
        policy.K = K;
        Bounds bounds{bounded, lower, upper};
        RowMatrixXd xs, us, xs_true;
        Index stepped = 0;
        double cost;
        {
          nb::gil_scoped_release unlocked;
          cost = forward(c.step, c.smoother, running, terminal, x0, xs_ref, us_ref, policy, alpha, Z, samples,
                         options(eps, false, false, false), bounds, xs, us, stepped, with_true ? &xs_true : nullptr);
        }
        nb::object true_states = nb::none();
        if (with_true) true_states = nb::cast(xs_true);
        return nb::make_tuple(xs, us, cost, stepped, true_states);
      }, "the line search's closed-loop rollout: (xs, us, cost, nodes stepped, the true rollout of us or None)")
      .def("ddp_forward_steps", [](Core& c, CostModel& running, CostModel& terminal, const VectorXd& x0,
                                   const RowRef& xs_ref, const RowRef& us_ref, const RowRef& k, const RowRef& K,
                                   const std::vector<double>& alphas, const RowRef& Z, Index samples, double eps,
                                   bool bounded, const VectorXd& lower, const VectorXd& upper) {
        Policy policy;
        policy.k = k;
        policy.K = K;
        std::vector<ForwardRollout> rollouts;
        {
          nb::gil_scoped_release unlocked;
          rollouts = forward_steps(c.smoother, running, terminal, c.step, x0, xs_ref, us_ref, policy, alphas, Z,
                                   samples, options(eps, false, false, false), Bounds{bounded, lower, upper});
        }
        nb::list out;
        for (const ForwardRollout& f : rollouts) out.append(nb::make_tuple(f.xs, f.us, f.cost, f.stepped));
        return out;
      }, "ddp_forward for several step lengths at once, one rollout per thread: [(xs, us, cost, stepped)]")
      .def("time_step", [](Core& c, const VectorXd& x, const RowRef& us, int number, int rounds) {
        StepTimings t = c.step.time_step(x, us, number, rounds);
        return nb::make_tuple(t.step, t.step_and_jacobian, t.kernels_step, t.kernels_step_and_jacobian);
      })
      .def("smoothed_rollout", [](Core& c, const VectorXd& x0, const RowRef& us, const RowRef& Z, Index samples,
                                  double eps, bool zero_order, bool derivatives, bool stderr_) {
        Estimates e;
        RowMatrixXd xs;
        {
          nb::gil_scoped_release unlocked;
          xs = c.smoother.rollout(x0, us, Z, samples, options(eps, zero_order, derivatives, stderr_), e);
        }
        return nb::make_tuple(xs, estimates(e));
      });

  nb::class_<CostModel>(m, "CostModel")
      .def(nb::init<const std::string&, int, int>(), nb::arg("model"), nb::arg("nx"), nb::arg("nu"))
      .def("add_control", &CostModel::add_control)
      .def("add_state", &CostModel::add_state)
      .def("add_frame", &CostModel::add_frame)
      .def("value", [](CostModel& c, const VectorXd& x, std::optional<VectorXd> u) {
        return c.value(x, u ? &*u : nullptr);
      }, nb::arg("x"), nb::arg("u").none())
      .def("derivatives", [](CostModel& c, const VectorXd& x, std::optional<VectorXd> u) {
        CostDerivatives d;
        c.derivatives(x, u ? &*u : nullptr, d);
        return nb::make_tuple(d.l, d.lx, d.lu, d.lxx, d.luu, d.lux);
      }, nb::arg("x"), nb::arg("u").none());

  m.def("trajectory_costs", [](CostModel& running, CostModel& terminal, const RowRef& xs, const RowRef& us) {
    TrajectoryCosts c;
    {
      nb::gil_scoped_release unlocked;
      c = trajectory_costs(running, terminal, xs, us);
    }
    return nb::make_tuple(c.cost, c.lx, c.lu, c.lxx, c.luu, c.lux);
  });
  m.def("ddp_backward", [](const RowRef& fx, const RowRef& fu, const RowRef& lx, const RowRef& lu, const RowRef& lxx,
                           const RowRef& luu, const RowRef& lux, double reg, const RowRef& us, bool bounded,
                           const VectorXd& lower, const VectorXd& upper) {
    TrajectoryCosts c;
    c.lx = lx;
    c.lu = lu;
    c.lxx = lxx;
    c.luu = luu;
    c.lux = lux;
    Policy p;
    {
      nb::gil_scoped_release unlocked;
      p = backward(fx, fu, c, reg, us, Bounds{bounded, lower, upper});
    }
    return nb::make_tuple(p.ok, p.k, p.K, p.dv1, p.dv2, p.qu_inf);
  });
}

// The compiled NCP time step: the C++ twin of src/rs_ocp/dynamics/{pinocchio_step,constraints,mode_system,
// derivatives}.py, which stay the readable reference (same algorithm, same order of the mode search).
//
//   v_free = v + dt M^-1 (B u - nle);  PGS on the Coulomb NCP (Delassus G = J M^-1 J^T, drift g = J v_free + b);
//   the impulses polished on the mode system of their modes; v+ = v_free + M^-1 J^T lambda;
//   q+ = integrate(q, dt v+).
// Shapes: x (nx = nq + nv), u (nu), tangent (ndx = 2 nv), lambda (nc).
#pragma once

#include <map>
#include <memory>
#include <string>
#include <vector>

#include <Eigen/Dense>
#include <pinocchio/multibody/model.hpp>
#include <pinocchio/multibody/data.hpp>
#include <pinocchio/constraints.hpp>
#include <pinocchio/algorithm/solvers/pgs-solver.hpp>
#include <pinocchio/algorithm/solvers/admm-solver.hpp>

#include "bench.hpp"
#include "constraints.hpp"
#include "model_text.hpp"

namespace rs_ocp {

using Eigen::MatrixXd;
using Eigen::VectorXd;
using Eigen::Index;
using RowMatrixXd = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

// The SVD of the velocity rows J_V (k, nv) of a mode set: J_V = [B N] diag(s, 0) [Wt; .], B (k, rank) its range,
// N (k, k - rank) the null space of J_V^T, Wt (rank, nv), s (rank)
struct Basis {
  MatrixXd B, N, Wt;
  VectorXd s;
};

struct Configuration {
  VectorXd q, v, nle, b, db_dgap;
  MatrixXd minv, J, G, G_solver;
  MatrixXd minv_jt, minv_b;   // M^-1 J^T (nv, nc) and M^-1 B (nv, nu), shared by the node's samples
  // the bases of the velocity-row sets V met so far at this configuration: the node's samples share J, and most
  // of them the same modes, so each SVD is computed once per node (cleared by Step::configure)
  mutable std::map<std::vector<Index>, std::shared_ptr<const Basis>> bases;
};

// What the mode system leaves free and how it is fixed (see mode_system.py's Selection)
struct Selection {
  std::vector<Index> V;
  std::shared_ptr<const Basis> basis;
  VectorXd target;
  bool coupled = false;
  const MatrixXd& B() const { return get().B; }
  const MatrixXd& N() const { return get().N; }
  const MatrixXd& Wt() const { return get().Wt; }
  const VectorXd& s() const { return get().s; }
  void clear() {   // no rows held (the buffers kept)
    V.clear();
    basis.reset();
    coupled = false;
  }

 private:
  const Basis& get() const {   // no rows held (no velocity rows, or no mode system solved): empty
    static const Basis empty;
    return basis ? *basis : empty;
  }
};

struct Solution {
  VectorXd x_next, v_next, lam, c;
  std::vector<int> modes;     // one per unit, pieces in order
  bool converged = true, polished = true;
  int iterations = 0;
  std::string fallback;
  Selection selection;
  // the LU of the accepted mode system's matrix where it is linear (no sliding equations): the matrix of the
  // implicit differentiation too, so the Jacobian reuses it (factorized: it holds one)
  Eigen::PartialPivLU<MatrixXd> lu;
  bool factorized = false;
};

// what the contact solves of one Step came to: steps solved (with constraints), steps whose PGS ran to its cap,
// and fallbacks (no exact mode set found: PGS's impulses kept)
struct ContactCounts {
  long steps = 0, at_cap = 0, fallbacks = 0;
  ContactCounts& operator+=(const ContactCounts& o) {
    steps += o.steps;
    at_cap += o.at_cap;
    fallbacks += o.fallbacks;
    return *this;
  }
};

struct Derivatives {
  MatrixXd fx, fu, dlam, dc;  // (ndx, ndx), (ndx, nu); with impulses (nc, ntheta), (nc, ntheta), else dlam may be empty
};

class Step {
 public:
  Step(const std::string& model_text, const MatrixXd& B, double dt, double baumgarte, double max_recovery_speed,
       double tol, int max_iter, bool warm_previous, int verify_every);
  void add_contact(int joint_id, int frame_id, const Eigen::Matrix4d& placement, double mu, double ground_height);
  void add_friction(const std::vector<int>& joints, const VectorXd& levels);
  void add_limits(const std::vector<int>& joints);
  // the round of the verified early stop after which the polish's whole search is tried, once (see step.cpp)
  static constexpr int kSearchRound = 8;
  // the most mode systems one polish solves (mode_system.MAX_MODE_SYSTEMS)
  static constexpr std::size_t kMaxModeSystems = 24;
  // Newton iterations without a fall of the residual after which a contradicting iterate ends a mode system
  // (mode_system.STALL_WINDOW)
  static constexpr int kStallWindow = 10;
  // verify_every: PGS stops early, short of its tolerance, once the exact solution at the modes of its current
  // impulses satisfies every condition of the NCP; tried every verify_every iterations (0: never)
  void configure_solver(double tol, int max_iter, bool warm_previous, int verify_every);

  int nq() const { return model_.nq; }
  int nv() const { return model_.nv; }
  int nu() const { return static_cast<int>(B_.cols()); }
  int nc() const { return static_cast<int>(nc_); }

  // whether a step starts PGS from the previous step's impulses (else from zero: the step is a function of (x, u))
  bool warm_previous() const { return warm_previous_; }

  void configure(const VectorXd& x, Configuration& cfg);
  void solve(const Configuration& cfg, const VectorXd& u, Solution& sol);
  void derivatives(const Configuration& cfg, const VectorXd& u, const Solution& sol, Derivatives& d,
                   bool impulses = false);

  // tangent-space operations on x = (q, v)
  VectorXd integrate(const VectorXd& x, const VectorXd& dx) const;
  VectorXd difference(const VectorXd& x0, const VectorXd& x1) const;

  // where the polish finds no exact modes from PGS's impulses, the polish from ADMM's (polish_from_admm), once:
  // at round kSearchRound of the verified early stop, else at PGS's cap
  bool admm_polish = true;
  const ContactCounts& contact_counts() const { return counts_; }
  void reset_contact_counts() { counts_ = ContactCounts(); }

  // timings from C++ of M samples at one node (see bench.cpp)
  StepTimings time_step(const VectorXd& x, const Eigen::Ref<const RowMatrixXd>& us, int number, int rounds);

 private:
  struct Rows {      // the row types of one mode set
    std::vector<Index> V, fixed;
    std::vector<double> target;
    std::vector<int> own;        // pieces with equations of their own (sliding contacts)
    std::vector<Index> free;     // the rows not fixed, ascending: the unknowns of the mode system
    std::vector<Index> position; // per row (nc), its index in free, or -1 for a fixed row
  };
  struct DerivativeWork {   // derivatives()'s buffers, kept between calls (see derivatives.cpp)
    VectorXd misfit, step, zero, held, lamV, BtlamV, xi;
    Rows rows;
    OwnEquations own;
    Loads loads, held_loads;
    JointVelocities joint_velocities;
    MatrixXd minv, A, turning, dv_next, C, C_free, J_free, vdq, R, CV, vxi, vxiV, sys, adjoint, jq, jv, fdq,
        minv_jt_free;
    Eigen::Matrix<double, 6, Eigen::Dynamic> dforce;
    Eigen::PartialPivLU<MatrixXd> lu;
  };
  struct ModeWork {   // the mode system's buffers, kept between calls (sizes repeat from sample to sample)
    RowTypes types;
    Rows rows;
    OwnEquations own;
    VectorXd residual, cV, lamV, selection_lamV, step, tau, v_free, g, lam_pgs, c_pgs, lam, c, lam_admm, lam_kept;
    std::vector<int> modes_kept;
    std::string fallback_kept;
    VectorXd turned, root, root_c;   // solve_modes' second start: its start, the first root and its c
    MatrixXd sys, GV;
    Selection sel;
    std::vector<int> current, tried;   // tried: the last mode set of contact_impulses' early stop
    std::vector<std::vector<int>> queue;
    std::vector<std::size_t> seen;
    std::vector<Violation> reasons, iterate_reasons;
    std::vector<double> newton_norms;   // max |residual| of each Newton iteration of one mode system
  };
  void bind(std::shared_ptr<Constraint> piece);
  // the bare kernels of time_step (see bench.cpp)
  void bare_step_kernels(const Configuration& cfg, const VectorXd& x, const Eigen::Ref<const RowMatrixXd>& us,
                         const std::vector<VectorXd>& v_next, const std::vector<int>& pgs_iterations);
  void bare_jacobian_kernels(const VectorXd& x, const Eigen::Ref<const RowMatrixXd>& us,
                             const std::vector<VectorXd>& v_next);
  // the pieces' loads of the impulses w / scale (nc), into loads (after the joint Jacobians at q)
  void impulse_loads(const MatrixXd& J, const VectorXd& w, double scale, Loads& loads);
  // out += sum over the contacts of J_i^T d(f_local) / dq (nv, nv): world-fixed forces turning with q
  void add_turning(const Loads& loads, MatrixXd& out);
  void identify(const VectorXd& lam, const VectorXd& c, std::vector<int>& modes) const;
  // the row types of `modes` into out (lam_ref: the impulses whose signs choose a sliding row's side)
  void rows(const VectorXd& lam_ref, const std::vector<int>& modes, Rows& out) const;
  // the own equations of rows.own into out
  void own_equations(const Rows& rows, const VectorXd& lam, const VectorXd& c, const MatrixXd& G, const MatrixXd* C,
                     const std::vector<int>& modes, OwnEquations& out) const;
  // the basis of J_V (cached in cfg), its coupling to the slip directions and the null-space target into sel
  void selection(const Configuration& cfg, const std::vector<Index>& V, const VectorXd& lam_ref,
                 const std::vector<int>& modes, Selection& sel) const;
  // the mode system's matrix on the rows not fixed (n, n), n = |free|, into out: rows B^T G_V, N^T (the null
  // space of J_V^T) and the own equations, columns the free impulses (a fixed impulse is known: it drops out)
  void system(const Selection& sel, const Rows& rows, const MatrixXd& G, const OwnEquations& own,
              MatrixXd& out) const;
  // Newton on the mode system of `modes` from lam_pgs; lu: its last factorization, linear: no sliding equations.
  // Newton ends without a solution once max |residual| has not fallen over kStallWindow iterations at impulses
  // that contradict their modes (a sliding contact pulling: no root of its cone equation is near); where it
  // ends so, or at its iteration cap, lam and c hold its last iterate and at_iterate is set
  bool solve_modes(const Configuration& cfg, const VectorXd& g, const VectorXd& lam_pgs,
                   const std::vector<int>& modes, double lam_tol, double vel_tol, VectorXd& lam, VectorXd& c,
                   Selection& sel, Eigen::PartialPivLU<MatrixXd>& lu, bool& linear, bool& at_iterate,
                   std::string& why) const;
  // Newton's iterations (at most `iterations`) on the mode system of rows rw, sel from lam (in/out); c, lu,
  // at_iterate, why as solve_modes'. solve_modes runs it once more from a root with a sliding contact's friction
  // along its slip, those frictions turned against their slip (Constraint::against_slip), and takes that
  // solution where it converges
  bool newton(const Configuration& cfg, const VectorXd& g, const Rows& rw, const Selection& sel,
              const std::vector<int>& modes, int iterations, double lam_tol, double vel_tol, VectorXd& lam,
              VectorXd& c, Eigen::PartialPivLU<MatrixXd>& lu, bool& at_iterate, std::string& why) const;
  // whether (lam, c) contradicts `modes` anywhere, at identify's tolerances (mode_system.contradicted)
  bool contradicted(const VectorXd& lam, const VectorXd& c, const std::vector<int>& modes) const;
  // whether (lam, c) contradicts `modes` anywhere, the reasons per unit into reasons
  bool contradicts(const VectorXd& lam, const VectorXd& c, const std::vector<int>& modes, double lam_tol,
                   double vel_tol, std::vector<Violation>& reasons) const;
  // the search over mode sets from sol.modes (at most max_systems mode systems): sol.lam, modes, selection
  // of the first consistent one (true), else sol.polished = false and sol.fallback says why (sol.lam kept)
  bool polish(const Configuration& cfg, const VectorXd& g, Solution& sol, std::size_t max_systems = kMaxModeSystems);
  // PGS from the guess with the verified early stop (verify_every_), then the polish: sol.lam, modes, ...
  void contact_impulses(const Configuration& cfg, const VectorXd& g, Solution& sol);
  // Pinocchio's constraint kernels (kernels.cpp, where their templates are compiled once): the constraint
  // Jacobian J (nc, nv) and gaps (nc) at q; PGS on the Coulomb NCP of (G, g) from `guess`, at most
  // max_iterations (converged?)
  void constraints_at(const VectorXd& q, MatrixXd& J, VectorXd& gap);
  bool pgs(const MatrixXd& G, const VectorXd& g, const VectorXd& guess, int max_iterations, VectorXd& lam,
           int& iterations);
  // Pinocchio's ADMM on the same NCP from `guess`, at most max_iterations (converged?)
  bool admm(const MatrixXd& G, const VectorXd& g, const VectorXd& guess, int max_iterations, VectorXd& lam,
            int& iterations);
  // where the polish found no exact mode set from PGS's impulses: the polish again from ADMM's (true: exact)
  bool polish_from_admm(const Configuration& cfg, const VectorXd& g, Solution& sol);
  void velocity_dq(const VectorXd& q, const VectorXd& velocity, MatrixXd& out,
                   const std::vector<Index>* position = nullptr);
  void force_dq(const Configuration& cfg, const VectorXd& w, MatrixXd& out);
  // the parts of derivatives(): d v+ / d theta at fixed impulses (A), d c / d theta at fixed impulses (C, the
  // free rows only when asked), d lambda / d theta from PGS's impulses (least squares) or from the selected
  // mode system (its right-hand side R; d v+ updated in place when the impulses' derivatives are not asked
  // for), and Fx, Fu from d v+
  void fixed_impulse_slope(const Configuration& cfg, const VectorXd& u, const VectorXd& lam, MatrixXd& A);
  void constraint_velocity_slope(const Configuration& cfg, const Solution& sol, const Rows& rw, const MatrixXd& A,
                                 bool free_rows_only, MatrixXd& C);
  void unpolished_impulse_slope(const Configuration& cfg, const Rows& rw, const OwnEquations& own,
                                const MatrixXd& C, MatrixXd& dlam);
  void mode_system_slope(const Configuration& cfg, const Solution& sol, const Rows& rw, const OwnEquations& own,
                         const MatrixXd& C, MatrixXd& R);
  void polished_impulse_slope(const Configuration& cfg, const Solution& sol, const Rows& rw, const OwnEquations& own,
                              const MatrixXd& C, bool impulses, MatrixXd& dv_next, MatrixXd& dlam);
  void state_jacobians(const Configuration& cfg, const Solution& sol, const MatrixXd& dv_next, Derivatives& d);
  int* unit_modes(std::vector<int>& modes, std::size_t piece) const { return modes.data() + unit_start_[piece]; }
  const int* unit_modes(const std::vector<int>& modes, std::size_t piece) const {
    return modes.data() + unit_start_[piece];
  }

  pinocchio::Model model_;
  pinocchio::Data data_;
  MatrixXd B_;
  double dt_, baumgarte_, max_recovery_speed_, tol_;
  int max_iter_, verify_every_ = 0;
  bool warm_previous_;
  std::vector<std::shared_ptr<const Constraint>> pieces_;   // immutable once bound: copies of a Step share them
  std::vector<Index> unit_start_;
  Index nc_ = 0, n_units_ = 0;
  DerivativeWork work_;
  mutable ModeWork modes_work_;   // scratch of the const mode-system methods
  bool kinematic_rows_ = false;   // some rows' J depends on q (contacts)
  std::vector<pinocchio::ConstraintModel> cmodels_;
  std::vector<pinocchio::ConstraintData> cdatas_;
  pinocchio::PGSConstraintSolver solver_;
  pinocchio::PGSSolverSettings settings_;
  pinocchio::ADMMSolverSettings admm_settings_;   // polish_from_admm's, at the same tolerances
  pinocchio::PGSSolverResult result_;
  VectorXd last_impulses_, zero_impulses_;   // PGS's guess: the previous step's impulses, or zero
  bool euclidean_ = true;
  ContactCounts counts_;
};

}  // namespace rs_ocp

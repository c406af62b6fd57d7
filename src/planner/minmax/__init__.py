"""A primal-dual interior-point method for local saddle points of constrained min-max problems.

Problem (after Copp & Hespanha's method for MPC/MHE):

    min_u max_z f(u, z; p)   subject to  Fu(u; p) >= 0  (min player),  Fz(u, z; p) >= 0  (max player).

One Lagrangian for both players, ``L = f - lam_u . Fu + lam_z . Fz``; with v = (u, z), F = (Fu, Fz),
J = dF/dv and S = diag(-1 on Fu rows, +1 on Fz rows) the perturbed KKT conditions are

    grad f + J^T S lam = 0,   lam o F = mu 1,   F > 0, lam > 0,   mu -> 0.

Newton's step is taken in condensed form: d_lam = mu/F - lam - diag(lam/F) J dv and

    W dv = -grad f - J^T S (mu / F),   W = hess L - J^T S diag(lam/F) J + diag(eps_u I, -eps_z I).

Inertia control makes the iteration seek a *local saddle* rather than any stationary point: W_zz must
be negative definite (Cholesky of -W_zz) and the Schur complement W_uu - W_uz W_zz^-1 W_zu positive
definite (a second Cholesky); these factors also solve the system. A failed factorisation grows the
offending eps tenfold and refactors; after a success each eps shrinks. A point is reported
converged only when the gradient of L, the complementarity and both eps are small, i.e. the
(barrier-augmented) second-order conditions of a local min-max hold there without regularisation.

Wrong inertia is corrected by modified Newton steps rather than by shifts alone (an eps
shift gives a zero step at an exactly stationary point that is not a saddle, and the barrier path of
a problem whose maxima lie on the boundary, e.g. the MPC/MHE of eq. 11 with Table 1's lambda_d,
bifurcates away from the interior):

* max player (``curvature_steps``): when W_zz + eps_tolerance I is not negative definite, a z-only
  step (u fixed) on the barrier merit phi(z) = f + mu sum log Fz, with W_zz shifted by a multiple of
  its top eigenvalue (More-Sorensen style; or its wrong-signed eigenvalues flipped, Gill-Murray style)
  plus pure negative-curvature trials along the top eigenvector up to the linearised boundary (these
  still move at an exactly stationary point); the best trial that increases phi and keeps F > 0
  wins; the moved constraints' multipliers keep their products lam F;
* min player: when the Schur complement is not positive definite its eigenvalues
  are flipped and floored in the factorisation (the step is then a descent direction of the reduced
  problem); the size of the flip counts as eps_u in the convergence test.

The step is the fraction-to-boundary step on the linearised constraints (primal) and on the
multipliers (dual, its own length), limited further for curved constraints by the root of their
quadratic model along the step (one evaluation at the full step) after one second-order correction
(without it a nearly active concave constraint, such as the target's speed bound, jams the step along
its tangent), then halved until the true constraints are strictly positive. The barrier parameter
follows either a monotone rule (mu -> min(0.2 mu, mu^1.5) after a long step close to the path,
"monotone") or a Mehrotra-style predictor ("predictor", default): W does not depend on mu, so the
affine (mu = 0) direction and the mu direction come from one factorisation. ``deadline`` is checked
before every iteration and inside the inertia-correction loop, so a solve ends at most about one
iteration after it.

Build once, solve many: :class:`MinMaxProblem` takes CasADi SX expressions, builds one CasADi Function
returning (f, grad f, F, J, hess L) and one returning F, optionally compiles them to C with the system
compiler (cached on disk by a hash of the generated source) and then solves from numpy warm starts.
The solver's scalar loops (step-length ratios, curved-constraint roots, strict feasibility, the
diagonal part of the condensed matrix) run as small C kernels built the same way (numpy twins with
identical results when there is no compiler), on persistent buffers passed by cached address.

Modules: ``settings`` (what a solve is asked and how it ended), ``problem`` (:class:`MinMaxProblem`:
the build and the solve, step by step), ``linalg`` (Cholesky factors, triangular solves), ``kernels``
(the scalar loops: ``kernels.c``, package data, and its numpy twins), ``evaluator`` (CasADi calls on
numpy buffers) and ``build_cache`` (the compiler and its disk cache: the planner's only I/O).
"""

from planner.minmax.build_cache import compiled_cache_dir
from planner.minmax.evaluator import Evaluator
from planner.minmax.kernels import Kernels as _Kernels  # noqa: F401  (its path before the split)
from planner.minmax.kernels import load_kernels as _load_kernels  # noqa: F401
from planner.minmax.problem import CompileMode, MinMaxProblem
from planner.minmax.settings import MinMaxResult, MinMaxSettings, MinMaxStatus

__all__ = ["CompileMode", "Evaluator", "MinMaxProblem", "MinMaxResult", "MinMaxSettings", "MinMaxStatus",
           "compiled_cache_dir"]

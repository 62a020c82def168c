//! # unioma-ot
//!
//! Optimal transport between structures, in pure Rust with no deep-learning dependency:
//!
//! - [`lp`]: exact OT linear programs (network simplex with warm starts; assignment for `n`
//!   against `n` uniform points);
//! - [`gw`]: exact Gromov–Wasserstein by conditional gradient with exact line search
//!   (square and KL losses, symmetric and asymmetric structures);
//! - [`fused`]: fused GW, structures and a feature cost `M` together;
//! - [`semirelaxed`]: semi-relaxed GW (only the first marginal fixed), by conditional gradient
//!   and by entropic mirror descent, fused or not;
//! - [`entropic`]: entropic and proximal-point GW on a stabilised Sinkhorn;
//! - [`lowrank`]: low-rank GW between point clouds (coupling and squared-Euclidean costs kept
//!   factorised: memory and time per iteration linear in the number of points);
//! - [`barycenter`]: weighted GW barycenters of structures of different sizes;
//! - [`fused_barycenter`]: fused GW barycenters of attributed structures (structure and node
//!   features);
//! - [`grad`]: GW value and gradients with the coupling held fixed;
//! - [`batch`]: many independent problems across threads.
//!
//! How UniOMA uses these solvers (the barycenter of stage 1, the couplings and fixed-coupling
//! gradients of stage 2): `docs/method.md` in the repository.
//!
//! Conventions follow POT (`ot.gromov`): `GW(T) = sum_{ijkl} L(C1_ik, C2_jl) T_ij T_kl`,
//! marginals default to uniform, the solve starts from `p qᵀ`.
//!
//! ```
//! use ndarray::array;
//! use unioma_ot::{gromov_wasserstein, GwOptions};
//! let c1 = array![[0.0, 1.0, 2.0], [1.0, 0.0, 1.0], [2.0, 1.0, 0.0]];
//! // The same structure with its points listed in another order.
//! let c2 = array![[0.0, 1.0, 1.0], [1.0, 0.0, 2.0], [1.0, 2.0, 0.0]];
//! let r = gromov_wasserstein(c1.view(), c2.view(), None, None, &GwOptions::default()).unwrap();
//! assert!(r.value.abs() < 1e-12);
//! ```
//!
//! Low-rank GW takes the point clouds themselves, and its memory grows linearly with them:
//!
//! ```
//! use ndarray::Array2;
//! use unioma_ot::{lowrank_gromov_wasserstein_samples, LowRankOptions};
//! // 1000 points on a 2-d spiral against 800 on a 3-d helix.
//! let xs = Array2::from_shape_fn((1000, 2), |(i, k)| {
//!     let t = i as f64 / 100.0;
//!     if k == 0 { t * t.cos() } else { t * t.sin() }
//! });
//! let xt = Array2::from_shape_fn((800, 3), |(i, k)| {
//!     let t = i as f64 / 80.0;
//!     [t.cos(), t.sin(), t / 3.0][k]
//! });
//! let opts = LowRankOptions { rank: Some(8), ..Default::default() };
//! let r = lowrank_gromov_wasserstein_samples(xs.view(), xt.view(), None, None, &opts).unwrap();
//! assert_eq!((r.q.dim(), r.r.dim()), ((1000, 8), (800, 8)));
//! assert!(r.value.is_finite() && r.value >= 0.0);
//! ```

#![warn(missing_docs)]

pub mod barycenter;
pub mod batch;
pub mod entropic;
pub mod error;
pub mod fused;
pub mod fused_barycenter;
pub mod grad;
pub mod gw;
mod linalg;
pub mod loss;
pub mod lowrank;
pub mod lp;
pub mod semirelaxed;
mod validate;

pub use barycenter::{
    gw_barycenter, gw_barycenter_from, BarycenterInput, BarycenterOptions, BarycenterResult,
    CouplingStart,
};
pub use batch::{
    solve_batch, solve_fused_batch, solve_semirelaxed_batch, FusedGwProblem, GwProblem,
    SemirelaxedProblem,
};
pub use entropic::{entropic_gromov_wasserstein, EntropicOptions, EntropicScheme, LogSinkhorn};
pub use error::{OtError, Result};
pub use fused::{fused_gromov_wasserstein, fused_gromov_wasserstein_from, FusedGwResult};
pub use fused_barycenter::{
    fgw_barycenter, FusedBarycenterOptions, FusedBarycenterResult, FusedInput, FusedStop,
};
pub use grad::{fixed_plan_gradients, gw_value, plan_permutation, FixedPlanGradients};
pub use gw::{
    gromov_wasserstein, gromov_wasserstein_from, GwOptions, GwResult, GwSolver, Symmetry,
};
pub use linalg::exp_in_place;
pub use loss::Loss;
pub use lowrank::{
    lowrank_gromov_wasserstein_samples, lowrank_gromov_wasserstein_samples_from, GammaInit,
    LowRankGwResult, LowRankOptions, LowRankStart,
};
pub use semirelaxed::{
    entropic_semirelaxed_fused_gromov_wasserstein, entropic_semirelaxed_gromov_wasserstein,
    semirelaxed_fused_gromov_wasserstein, semirelaxed_gromov_wasserstein,
    semirelaxed_gromov_wasserstein_from, SemirelaxedEntropicOptions, SemirelaxedGwResult,
};
pub use validate::{first_non_finite, marginal_sum_tol, pow2_scale, MARGINAL_SUM_TOL};

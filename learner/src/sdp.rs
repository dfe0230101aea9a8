//! A small, generic builder for the convex programs CDSP solves: least-squares objectives over
//! matrix-valued decision variables, subject to linear matrix inequalities (LMIs), linear
//! equalities and scalar inequalities, solved with clarabel's PSD cones.
//!
//! Both learners use it. Position (issue 3): with the gating fixed, find `Y_k = M A_k` and
//! `M` minimising `Σ_n ‖Σ_k h_k(x_n) Y_k (x_n − x*) − M ẋ_n‖²` subject to
//! `Y_k + Y_kᵀ + γ M ⪯ −ε I` and `M ⪰ I`; or, with `M` fixed, find `A_k` minimising the
//! paper's Eq. 23 subject to `A_kᵀ M + M A_k + γ M ⪯ −ε I`. Orientation (issue 4): blocks
//! `A_ω^k` (3×3) of an `n_out × n_in` matrix per component, with the LMI on the `A_ω` block
//! only, plus extra conditions on `A_q` (e.g. `sym(A_q) ⪰ ε I`).
//!
//! # Model of the problem
//!
//! Decision variables are scalars `z ∈ R^n`, created in groups:
//! - [`SdpBuilder::matrix_var`] → [`MatVar`] (a dense `rows × cols` matrix, every entry free),
//!   [`SdpBuilder::matrix_var_masked`] (entries where the mask is `false` are fixed to zero and
//!   cost no variable), [`MatVar::sub`] (a block view, e.g. the `A_ω` block of `A_k`);
//! - [`SdpBuilder::sym_var`] → [`SymVar`] (a symmetric `n × n` matrix, `n(n+1)/2` variables);
//! - [`SdpBuilder::scalar_var`] → [`Var`].
//!
//! Scalar affine expressions are [`LinExpr`] (`constant + Σ coef · var`); matrix entries are
//! obtained with [`MatVar::entry`] / [`SymVar::entry`]. Symmetric affine matrix expressions are
//! [`SymExpr`], built from [`SymExpr::from_sym`] (`M`), [`SymExpr::sym_of`] (`Y + Yᵀ`),
//! [`SymExpr::congruence`]-free helpers such as [`SymExpr::add_scaled`],
//! [`SymExpr::add_identity`], [`SymExpr::from_fn`] for anything else (e.g. `Aᵀ M₀ + M₀ A` with
//! a constant `M₀`: see [`SymExpr::lyapunov_fixed_metric`]).
//!
//! The objective is `½ Σ_rows w (a·z + c − y)² + ½ λ ‖z_S − z₀‖² + q·z`: add rows with
//! [`SdpBuilder::add_ls_row`] (sparse) or [`SdpBuilder::add_ls_row_dense`] (fast path: a list
//! of variables and their coefficients), proximal / ridge terms with [`SdpBuilder::add_prox`],
//! linear terms with [`SdpBuilder::add_linear_cost`]. Rows are accumulated into a dense Gram
//! matrix at once, so millions of rows are cheap; the solver only sees an `n × n` quadratic.
//!
//! Constraints: [`SdpBuilder::add_psd`] (`S ⪰ 0`), [`SdpBuilder::add_nsd`] (`S ⪯ 0`),
//! [`SdpBuilder::add_eq`] (`e = 0`), [`SdpBuilder::add_nonneg`] (`e ≥ 0`).
//!
//! [`SdpBuilder::solve`] returns an [`SdpSolution`] (or [`LearnerError::Solver`] naming the
//! clarabel status); read values back with [`SdpSolution::mat`], [`SdpSolution::sym`],
//! [`SdpSolution::value`]. Solving is deterministic: no time limits are set.
//!
//! Scaling matters to interior-point solvers: keep data roughly unit-sized (the position
//! learner normalises positions by the data radius and time by the demo duration first).
//!
//! # Example: a contracting linear system fitted to data
//!
//! ```
//! use learner::sdp::{SdpBuilder, SdpSettings, SymExpr};
//! use nalgebra::DMatrix;
//! // data from x' = A x with A = [[-1, 2], [-2, -1]] (contracting in the identity metric)
//! let xs = [[1.0, 0.0], [0.0, 1.0], [1.0, 1.0], [-0.5, 2.0]];
//! let a_true = DMatrix::from_row_slice(2, 2, &[-1.0, 2.0, -2.0, -1.0]);
//! let mut b = SdpBuilder::new();
//! let a = b.matrix_var(2, 2);
//! for x in xs {
//!     let xd = &a_true * nalgebra::DVector::from_row_slice(&x);
//!     for r in 0..2 {
//!         // row: Σ_c A[r,c] x_c ≈ ẋ_r
//!         let vars: Vec<_> = (0..2).map(|c| a.var(r, c).unwrap()).collect();
//!         b.add_ls_row_dense(&vars, &x, xd[r], 1.0);
//!     }
//! }
//! // Aᵀ I + I A + 0.1 I ⪯ -1e-3 I
//! let mut lmi = SymExpr::lyapunov_fixed_metric(&a, &DMatrix::identity(2, 2));
//! lmi.add_identity(0.1 + 1e-3);
//! b.add_nsd(lmi);
//! let sol = b.solve(&SdpSettings::default()).unwrap();
//! let a_fit = sol.mat(&a);
//! assert!((a_fit - a_true).amax() < 1e-4);
//! ```

use crate::error::{LearnerError, Result, SolverProblem};
use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT};
use nalgebra::DMatrix;

// BLAS/LAPACK: clarabel (feature `sdp-netlib`) names blas_src/lapack_src itself; the workspace
// patches netlib-src to tools/netlib-src, Debian's reference libraries (the same bits on any CPU).

/// Index of one scalar decision variable.
pub type Var = usize;

/// An affine scalar expression `constant + Σ coef · var`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct LinExpr {
    /// The constant part.
    pub constant: f64,
    /// `(variable, coefficient)` pairs; repeated variables add up.
    pub terms: Vec<(Var, f64)>,
}

impl LinExpr {
    /// The constant expression `c`.
    pub fn constant(c: f64) -> Self {
        LinExpr { constant: c, terms: Vec::new() }
    }
    /// The expression `coef · v`.
    pub fn var(v: Var, coef: f64) -> Self {
        LinExpr { constant: 0.0, terms: vec![(v, coef)] }
    }
    /// `self += s · other`.
    pub fn add_scaled(&mut self, other: &LinExpr, s: f64) {
        if s == 0.0 {
            return;
        }
        self.constant += s * other.constant;
        self.terms.extend(other.terms.iter().map(|&(v, c)| (v, s * c)));
    }
    /// `self += coef · v`.
    pub fn add_term(&mut self, v: Var, coef: f64) {
        if coef != 0.0 {
            self.terms.push((v, coef));
        }
    }
    /// Merge repeated variables and drop zero coefficients (sorted by variable).
    pub fn compact(&mut self) {
        self.terms.sort_by_key(|t| t.0);
        let mut out: Vec<(Var, f64)> = Vec::with_capacity(self.terms.len());
        for &(v, c) in &self.terms {
            match out.last_mut() {
                Some(last) if last.0 == v => last.1 += c,
                _ => out.push((v, c)),
            }
        }
        out.retain(|t| t.1 != 0.0);
        self.terms = out;
    }
}

/// A dense `rows × cols` matrix of decision variables; an entry may be fixed to zero.
#[derive(Clone, Debug)]
pub struct MatVar {
    rows: usize,
    cols: usize,
    /// Column-major; `None` = fixed to 0.
    vars: Vec<Option<Var>>,
}

impl MatVar {
    /// Number of rows.
    pub fn rows(&self) -> usize {
        self.rows
    }
    /// Number of columns.
    pub fn cols(&self) -> usize {
        self.cols
    }
    /// The variable at `(r, c)`, or `None` if that entry is fixed to zero.
    pub fn var(&self, r: usize, c: usize) -> Option<Var> {
        self.vars[c * self.rows + r]
    }
    /// The entry `(r, c)` as an expression (the zero expression for a fixed entry).
    pub fn entry(&self, r: usize, c: usize) -> LinExpr {
        match self.var(r, c) {
            Some(v) => LinExpr::var(v, 1.0),
            None => LinExpr::default(),
        }
    }
    /// The block of `nr × nc` entries starting at `(r0, c0)`, sharing this matrix's variables.
    pub fn sub(&self, r0: usize, c0: usize, nr: usize, nc: usize) -> MatVar {
        assert!(r0 + nr <= self.rows && c0 + nc <= self.cols, "MatVar::sub out of range");
        let mut vars = Vec::with_capacity(nr * nc);
        for c in 0..nc {
            for r in 0..nr {
                vars.push(self.var(r0 + r, c0 + c));
            }
        }
        MatVar { rows: nr, cols: nc, vars }
    }
    /// Every free variable, column-major.
    pub fn free_vars(&self) -> Vec<Var> {
        self.vars.iter().flatten().copied().collect()
    }
}

/// A symmetric `n × n` matrix of decision variables (`n(n+1)/2` of them).
#[derive(Clone, Debug)]
pub struct SymVar {
    n: usize,
    /// Upper triangle, column-major: (0,0), (0,1), (1,1), (0,2), …
    vars: Vec<Var>,
}

impl SymVar {
    /// The dimension `n`.
    pub fn n(&self) -> usize {
        self.n
    }
    /// The variable holding entries `(r, c)` and `(c, r)`.
    pub fn var(&self, r: usize, c: usize) -> Var {
        let (i, j) = if r <= c { (r, c) } else { (c, r) };
        self.vars[j * (j + 1) / 2 + i]
    }
    /// The entry `(r, c)` as an expression.
    pub fn entry(&self, r: usize, c: usize) -> LinExpr {
        LinExpr::var(self.var(r, c), 1.0)
    }
    /// All variables (upper triangle, column-major).
    pub fn vars(&self) -> &[Var] {
        &self.vars
    }
}

/// A symmetric affine matrix expression `S₀ + Σ z_i S_i` (only the upper triangle is stored).
#[derive(Clone, Debug)]
pub struct SymExpr {
    n: usize,
    /// Upper triangle, column-major, like [`SymVar`].
    entries: Vec<LinExpr>,
}

impl SymExpr {
    /// The zero `n × n` expression.
    pub fn zeros(n: usize) -> Self {
        SymExpr { n, entries: vec![LinExpr::default(); n * (n + 1) / 2] }
    }
    /// Dimension.
    pub fn n(&self) -> usize {
        self.n
    }
    fn idx(r: usize, c: usize) -> usize {
        let (i, j) = if r <= c { (r, c) } else { (c, r) };
        j * (j + 1) / 2 + i
    }
    /// The expression at `(r, c)` (= `(c, r)`).
    pub fn entry(&self, r: usize, c: usize) -> &LinExpr {
        &self.entries[Self::idx(r, c)]
    }
    /// Mutable access to entry `(r, c)` (= `(c, r)`).
    pub fn entry_mut(&mut self, r: usize, c: usize) -> &mut LinExpr {
        &mut self.entries[Self::idx(r, c)]
    }
    /// Build from a function giving the upper-triangle entry `(r, c)`, `r ≤ c`.
    pub fn from_fn(n: usize, mut f: impl FnMut(usize, usize) -> LinExpr) -> Self {
        let mut e = SymExpr::zeros(n);
        for c in 0..n {
            for r in 0..=c {
                e.entries[Self::idx(r, c)] = f(r, c);
            }
        }
        e
    }
    /// The symmetric variable itself (`M`).
    pub fn from_sym(m: &SymVar) -> Self {
        SymExpr::from_fn(m.n, |r, c| m.entry(r, c))
    }
    /// `Y + Yᵀ` for a square matrix variable `Y`.
    pub fn sym_of(y: &MatVar) -> Self {
        assert_eq!(y.rows, y.cols, "SymExpr::sym_of needs a square matrix");
        SymExpr::from_fn(y.rows, |r, c| {
            let mut e = y.entry(r, c);
            e.add_scaled(&y.entry(c, r), 1.0);
            e
        })
    }
    /// `Aᵀ M₀ + M₀ A` for a square matrix variable `A` and a constant symmetric `M₀`.
    pub fn lyapunov_fixed_metric(a: &MatVar, m0: &DMatrix<f64>) -> Self {
        let n = a.rows;
        assert!(a.cols == n && m0.nrows() == n && m0.ncols() == n, "dimension mismatch");
        SymExpr::from_fn(n, |r, c| {
            // (Aᵀ M₀)_{rc} = Σ_i A_{ir} M₀_{ic};  (M₀ A)_{rc} = Σ_i M₀_{ri} A_{ic}
            let mut e = LinExpr::default();
            for i in 0..n {
                if let Some(v) = a.var(i, r) {
                    e.add_term(v, m0[(i, c)]);
                }
                if let Some(v) = a.var(i, c) {
                    e.add_term(v, m0[(r, i)]);
                }
            }
            e
        })
    }
    /// A constant symmetric matrix (upper triangle of `m` is used).
    pub fn constant(m: &DMatrix<f64>) -> Self {
        SymExpr::from_fn(m.nrows(), |r, c| LinExpr::constant(m[(r, c)]))
    }
    /// `self += s · other`.
    pub fn add_scaled(&mut self, other: &SymExpr, s: f64) {
        assert_eq!(self.n, other.n, "SymExpr dimension mismatch");
        for (a, b) in self.entries.iter_mut().zip(&other.entries) {
            a.add_scaled(b, s);
        }
    }
    /// `self += c · I`.
    pub fn add_identity(&mut self, c: f64) {
        for i in 0..self.n {
            self.entries[Self::idx(i, i)].constant += c;
        }
    }
    /// `−self`.
    pub fn negated(&self) -> Self {
        let mut e = SymExpr::zeros(self.n);
        e.add_scaled(self, -1.0);
        e
    }
    /// Evaluate at a point `z`.
    pub fn eval(&self, z: &[f64]) -> DMatrix<f64> {
        let mut m = DMatrix::zeros(self.n, self.n);
        for c in 0..self.n {
            for r in 0..=c {
                let v = eval_lin(&self.entries[Self::idx(r, c)], z);
                m[(r, c)] = v;
                m[(c, r)] = v;
            }
        }
        m
    }
}

fn eval_lin(e: &LinExpr, z: &[f64]) -> f64 {
    e.constant + e.terms.iter().map(|&(v, c)| c * z[v]).sum::<f64>()
}

/// Solver settings (a thin, deterministic subset of clarabel's).
#[derive(Clone, Debug)]
pub struct SdpSettings {
    /// Interior-point iteration limit.
    pub max_iter: u32,
    /// Absolute / relative gap and feasibility tolerances.
    pub tol: f64,
    /// Accept clarabel's `AlmostSolved` (reduced accuracy) as a solution.
    pub accept_almost: bool,
    /// Print clarabel's iteration log.
    pub verbose: bool,
}

impl Default for SdpSettings {
    fn default() -> Self {
        SdpSettings { max_iter: 200, tol: 1e-8, accept_almost: true, verbose: false }
    }
}

/// A solved program.
#[derive(Clone, Debug)]
pub struct SdpSolution {
    /// Values of all variables.
    pub x: Vec<f64>,
    /// Objective value, including the constant of the least-squares rows.
    pub objective: f64,
    /// `true` if clarabel reported full accuracy (`Solved`), `false` for `AlmostSolved`.
    pub full_accuracy: bool,
    /// Interior-point iterations used.
    pub iterations: u32,
}

impl SdpSolution {
    /// Value of an affine expression.
    pub fn value(&self, e: &LinExpr) -> f64 {
        eval_lin(e, &self.x)
    }
    /// Value of a matrix variable.
    pub fn mat(&self, m: &MatVar) -> DMatrix<f64> {
        DMatrix::from_fn(m.rows, m.cols, |r, c| m.var(r, c).map_or(0.0, |v| self.x[v]))
    }
    /// Value of a symmetric variable.
    pub fn sym(&self, m: &SymVar) -> DMatrix<f64> {
        DMatrix::from_fn(m.n, m.n, |r, c| self.x[m.var(r, c)])
    }
    /// Value of a symmetric expression.
    pub fn sym_expr(&self, e: &SymExpr) -> DMatrix<f64> {
        e.eval(&self.x)
    }
}

/// Builder of one convex program; see the module docs.
#[derive(Clone, Debug, Default)]
pub struct SdpBuilder {
    n: usize,
    /// Dense Gram matrix of the quadratic objective (n × n, row-major, full).
    gram: Vec<f64>,
    gram_n: usize,
    lin: Vec<f64>,
    obj_const: f64,
    eqs: Vec<LinExpr>,
    nonneg: Vec<LinExpr>,
    psd: Vec<SymExpr>,
}

impl SdpBuilder {
    /// An empty program.
    pub fn new() -> Self {
        SdpBuilder::default()
    }
    /// Number of scalar variables so far.
    pub fn n_vars(&self) -> usize {
        self.n
    }
    /// A new free scalar variable.
    pub fn scalar_var(&mut self) -> Var {
        self.n += 1;
        self.n - 1
    }
    /// A new dense `rows × cols` matrix variable.
    pub fn matrix_var(&mut self, rows: usize, cols: usize) -> MatVar {
        self.matrix_var_masked(rows, cols, |_, _| true)
    }
    /// A new `rows × cols` matrix variable whose entries with `free(r, c) == false` are fixed
    /// to zero (they cost no variable).
    pub fn matrix_var_masked(
        &mut self,
        rows: usize,
        cols: usize,
        free: impl Fn(usize, usize) -> bool,
    ) -> MatVar {
        let mut vars = Vec::with_capacity(rows * cols);
        for c in 0..cols {
            for r in 0..rows {
                vars.push(if free(r, c) { Some(self.scalar_var()) } else { None });
            }
        }
        MatVar { rows, cols, vars }
    }
    /// A new symmetric `n × n` matrix variable.
    pub fn sym_var(&mut self, n: usize) -> SymVar {
        let vars = (0..n * (n + 1) / 2).map(|_| self.scalar_var()).collect();
        SymVar { n, vars }
    }

    fn grow_gram(&mut self) {
        if self.gram_n == self.n {
            return;
        }
        let n = self.n;
        let mut g = vec![0.0; n * n];
        for r in 0..self.gram_n {
            g[r * n..r * n + self.gram_n].copy_from_slice(&self.gram[r * self.gram_n..(r + 1) * self.gram_n]);
        }
        self.gram = g;
        self.gram_n = n;
        self.lin.resize(n, 0.0);
    }

    /// Add `½ w (Σ_i coefs[i] · z[vars[i]] − target)²` to the objective.
    pub fn add_ls_row_dense(&mut self, vars: &[Var], coefs: &[f64], target: f64, w: f64) {
        debug_assert_eq!(vars.len(), coefs.len());
        self.grow_gram();
        let n = self.gram_n;
        for (i, (&vi, &ci)) in vars.iter().zip(coefs).enumerate() {
            if ci == 0.0 {
                continue;
            }
            let wci = w * ci;
            for (j, (&vj, &cj)) in vars[..=i].iter().zip(&coefs[..=i]).enumerate() {
                // Stored in the lower triangle (row ≥ col); a repeated variable's cross term
                // lands on the diagonal twice.
                let (r, c) = if vi >= vj { (vi, vj) } else { (vj, vi) };
                let k = if j != i && vi == vj { 2.0 } else { 1.0 };
                self.gram[r * n + c] += k * wci * cj;
            }
            self.lin[vi] -= wci * target;
        }
        self.obj_const += 0.5 * w * target * target;
    }

    /// Add `½ w (e(z) − target)²` to the objective.
    pub fn add_ls_row(&mut self, e: &LinExpr, target: f64, w: f64) {
        let mut e = e.clone();
        e.compact();
        let vars: Vec<Var> = e.terms.iter().map(|t| t.0).collect();
        let coefs: Vec<f64> = e.terms.iter().map(|t| t.1).collect();
        self.add_ls_row_dense(&vars, &coefs, target - e.constant, w);
    }

    /// Add `½ λ Σ_i (z[vars[i]] − center[i])²` (a ridge term when `center` is zero).
    pub fn add_prox(&mut self, vars: &[Var], center: &[f64], lambda: f64) {
        for (&v, &c) in vars.iter().zip(center) {
            self.add_ls_row_dense(&[v], &[1.0], c, lambda);
        }
    }

    /// Add the linear term `e(z)` to the objective.
    pub fn add_linear_cost(&mut self, e: &LinExpr) {
        self.grow_gram();
        self.obj_const += e.constant;
        for &(v, c) in &e.terms {
            self.lin[v] += c;
        }
    }

    /// Constrain `S ⪰ 0`.
    pub fn add_psd(&mut self, s: SymExpr) {
        self.psd.push(s);
    }
    /// Constrain `S ⪯ 0`.
    pub fn add_nsd(&mut self, s: SymExpr) {
        self.psd.push(s.negated());
    }
    /// Constrain `e = 0`.
    pub fn add_eq(&mut self, e: LinExpr) {
        self.eqs.push(e);
    }
    /// Constrain `e ≥ 0`.
    pub fn add_nonneg(&mut self, e: LinExpr) {
        self.nonneg.push(e);
    }

    /// Solve with clarabel.
    pub fn solve(&self, settings: &SdpSettings) -> Result<SdpSolution> {
        let n = self.n;
        if n == 0 {
            return Err(LearnerError::Solver { problem: SolverProblem::NoVariables });
        }
        let mut me = self.clone();
        me.grow_gram();
        // P: upper triangle (clarabel reads the upper part), from the lower-stored Gram rows.
        let (mut pi, mut pj, mut pv) = (Vec::new(), Vec::new(), Vec::new());
        for r in 0..n {
            for c in 0..=r {
                let v = me.gram[r * n + c];
                if v != 0.0 {
                    // row-major lower entry (r, c) ↔ upper entry (c, r)
                    pi.push(c);
                    pj.push(r);
                    pv.push(v);
                }
            }
        }
        let p = CscMatrix::new_from_triplets(n, n, pi, pj, pv);

        // Constraints as s = b − A z ∈ K, with s the affine expression's value.
        let (mut ai, mut aj, mut av) = (Vec::new(), Vec::new(), Vec::new());
        let mut b = Vec::new();
        let mut cones = Vec::new();
        let mut row = 0usize;
        let mut push_expr = |e: &LinExpr, scale: f64, row: usize, b: &mut Vec<f64>| {
            b.push(scale * e.constant);
            for &(v, c) in &e.terms {
                if v >= n {
                    continue;
                }
                ai.push(row);
                aj.push(v);
                av.push(-scale * c);
            }
        };
        if !me.eqs.is_empty() {
            for e in &me.eqs {
                push_expr(e, 1.0, row, &mut b);
                row += 1;
            }
            cones.push(SupportedConeT::ZeroConeT(me.eqs.len()));
        }
        if !me.nonneg.is_empty() {
            for e in &me.nonneg {
                push_expr(e, 1.0, row, &mut b);
                row += 1;
            }
            cones.push(SupportedConeT::NonnegativeConeT(me.nonneg.len()));
        }
        let sqrt2 = std::f64::consts::SQRT_2;
        for s in &me.psd {
            if s.n == 1 {
                push_expr(&s.entries[0], 1.0, row, &mut b);
                row += 1;
                cones.push(SupportedConeT::NonnegativeConeT(1));
                continue;
            }
            for c in 0..s.n {
                for r in 0..=c {
                    let scale = if r == c { 1.0 } else { sqrt2 };
                    push_expr(&s.entries[SymExpr::idx(r, c)], scale, row, &mut b);
                    row += 1;
                }
            }
            cones.push(SupportedConeT::PSDTriangleConeT(s.n));
        }
        if let Some(bad) = av.iter().chain(b.iter()).chain(me.lin.iter()).find(|v| !v.is_finite()) {
            return Err(LearnerError::Solver { problem: SolverProblem::NonFinite { value: *bad } });
        }
        let a = CscMatrix::new_from_triplets(row, n, ai, aj, av);
        let cl = DefaultSettingsBuilder::default()
            .verbose(settings.verbose)
            .max_iter(settings.max_iter)
            .tol_gap_abs(settings.tol)
            .tol_gap_rel(settings.tol)
            .tol_feas(settings.tol)
            .build()
            .map_err(|e| LearnerError::Solver {
                problem: SolverProblem::Rejected { what: "settings", detail: format!("{e:?}") },
            })?;
        let mut solver =
            DefaultSolver::new(&p, &me.lin, &a, &b, &cones, cl).map_err(|e| LearnerError::Solver {
                problem: SolverProblem::Rejected { what: "problem", detail: format!("{e:?}") },
            })?;
        solver.solve();
        let sol = &solver.solution;
        let full = match sol.status {
            SolverStatus::Solved => true,
            SolverStatus::AlmostSolved if settings.accept_almost => false,
            st => {
                return Err(LearnerError::Solver {
                    problem: SolverProblem::Status { status: format!("{st:?}"), iterations: sol.iterations },
                })
            }
        };
        Ok(SdpSolution {
            x: sol.x.clone(),
            objective: sol.obj_val + me.obj_const,
            full_accuracy: full,
            iterations: sol.iterations,
        })
    }
}

/// Largest eigenvalue of a symmetric matrix (symmetrised first, so rounding is harmless).
pub fn max_eig(m: &DMatrix<f64>) -> f64 {
    let s = (m + m.transpose()) * 0.5;
    s.symmetric_eigenvalues().iter().copied().fold(f64::NEG_INFINITY, f64::max)
}

/// Smallest eigenvalue of a symmetric matrix.
pub fn min_eig(m: &DMatrix<f64>) -> f64 {
    let s = (m + m.transpose()) * 0.5;
    s.symmetric_eigenvalues().iter().copied().fold(f64::INFINITY, f64::min)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lmi_and_metric_jointly() {
        // Y = M A with M ⪰ I, Y + Yᵀ + γ M ⪯ −ε I; fit A from data of a stable non-normal system
        // that is not contracting in the identity metric.
        let a_true = DMatrix::from_row_slice(2, 2, &[-1.0, 8.0, 0.0, -1.0]);
        assert!(max_eig(&(a_true.transpose() + &a_true)) > 0.0);
        let mut b = SdpBuilder::new();
        let y = b.matrix_var(2, 2);
        let m = b.sym_var(2);
        let xs = [[1.0, 0.0], [0.0, 1.0], [1.0, -1.0], [0.3, 0.7]];
        for x in xs {
            let xd = &a_true * nalgebra::DVector::from_row_slice(&x);
            for r in 0..2 {
                // (Y x)_r − (M ẋ)_r
                let mut e = LinExpr::default();
                for c in 0..2 {
                    e.add_term(y.var(r, c).unwrap(), x[c]);
                    e.add_term(m.var(r, c), -xd[c]);
                }
                b.add_ls_row(&e, 0.0, 1.0);
            }
        }
        let gamma = 0.1;
        let eps = 1e-4;
        let mut lmi = SymExpr::sym_of(&y);
        lmi.add_scaled(&SymExpr::from_sym(&m), gamma);
        lmi.add_identity(eps);
        b.add_nsd(lmi.clone());
        let mut norm = SymExpr::from_sym(&m);
        norm.add_identity(-1.0);
        b.add_psd(norm);
        let sol = b.solve(&SdpSettings::default()).unwrap();
        let mv = sol.sym(&m);
        let yv = sol.mat(&y);
        assert!(min_eig(&mv) >= 1.0 - 1e-6);
        assert!(max_eig(&sol.sym_expr(&lmi)) <= 1e-6);
        let a = mv.clone().try_inverse().unwrap() * yv;
        assert!((a - a_true).amax() < 1e-3, "A recovered exactly: the truth is feasible");
    }

    #[test]
    fn infeasible_reports_status() {
        let mut b = SdpBuilder::new();
        let m = b.sym_var(2);
        let mut lo = SymExpr::from_sym(&m);
        lo.add_identity(-1.0);
        b.add_psd(lo); // M ⪰ I
        let mut hi = SymExpr::from_sym(&m);
        hi.add_identity(0.5);
        b.add_nsd(hi); // M ⪯ −0.5 I
        let err = b.solve(&SdpSettings::default()).unwrap_err();
        assert!(format!("{err}").contains("Infeasible"), "{err}");
    }

    #[test]
    fn masked_and_equalities() {
        let mut b = SdpBuilder::new();
        let a = b.matrix_var_masked(2, 3, |r, c| r != c);
        assert_eq!(a.free_vars().len(), 4);
        let blk = a.sub(0, 1, 2, 2);
        assert_eq!(blk.var(1, 0), None); // entry (1,1) of a is fixed
                                         // a01 + a10 = 2, minimise ‖free vars‖²
        let mut e = a.entry(0, 1);
        e.add_scaled(&a.entry(1, 0), 1.0);
        e.constant = -2.0;
        b.add_eq(e);
        b.add_prox(&a.free_vars(), &[0.0; 4], 1.0);
        let sol = b.solve(&SdpSettings::default()).unwrap();
        let v = sol.mat(&a);
        assert!((v[(0, 1)] - 1.0).abs() < 1e-6 && (v[(1, 0)] - 1.0).abs() < 1e-6);
        assert_eq!(v[(0, 0)], 0.0);
    }
}

//! The Bayes tree: cliques of frontal variables, each a Gaussian conditional on its
//! separator, eliminated multifrontally with dense faer kernels.

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::llt::factor::{cholesky_in_place, cholesky_in_place_scratch};
use faer::linalg::matmul::matmul;
use faer::linalg::triangular_solve::{
    solve_lower_triangular_in_place, solve_upper_triangular_in_place,
};
use faer::prelude::{Reborrow, ReborrowMut};
use faer::{Accum, Mat, MatMut, Par};
use nalgebra::DVector;

use super::dense::{column, column_mut, Dense};
use super::hessian::HessianFactor;
use crate::linear::{add, offsets};

/// No clique, no position.
pub(crate) const NONE: usize = usize::MAX;

/// One clique: `p(frontals | separator)` as the conditional `Lᵀ δ_F + S δ_S = d`.
#[derive(Debug, Clone)]
pub(crate) struct Clique {
    /// Frontal variables (slots), in elimination order.
    pub frontals: Vec<usize>,
    /// Separator variables (slots), in elimination order.
    pub separator: Vec<usize>,
    /// The parent clique (arena index), or `NONE` at a root.
    pub parent: usize,
    /// Child cliques (arena indices).
    pub children: Vec<usize>,
    /// Lower Cholesky factor of the frontal information block.
    pub l: Dense,
    /// `Sᵀ`, `S = L⁻¹ H_FS`: its column `i` is `S`'s row `i`, for the back-substitution's
    /// dot products.
    pub st: Dense,
    /// `-L⁻¹ g_F`.
    pub d: Vec<f64>,
    /// This clique's subtree marginalised onto its separator: what a re-elimination above
    /// it takes in place of the subtree (GTSAM's cached factor).
    pub marginal: HessianFactor,
}

/// The variables a clique was eliminated with could not be: its frontal block is not
/// positive definite, so the named variable (slot) is unconstrained in some direction.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Indeterminate(pub usize);

/// Scratch reused across updates.
#[derive(Default)]
pub(crate) struct Scratch {
    /// Position of each variable in the current ordering, or `NONE`.
    pub position: Vec<usize>,
    /// Free for the caller: an index per variable, `NONE` between uses.
    pub index: Vec<usize>,
    work: Work,
}

/// What eliminating one clique needs besides its factors.
#[derive(Default)]
struct Work {
    /// Offset of each variable in the clique being assembled, `NONE` between uses.
    local: Vec<usize>,
    /// The clique's dense information and linear term.
    information: Vec<f64>,
    linear: Vec<f64>,
    /// One factor's runs, as [`runs_of`] finds them.
    runs: Vec<Run>,
    /// The Cholesky kernel's scratch, for frontal blocks up to `cholesky_dim`.
    cholesky: Option<MemBuffer>,
    cholesky_dim: usize,
}

impl Scratch {
    /// Makes room for `n` variables.
    pub fn grow(&mut self, n: usize) {
        self.position.resize(n, NONE);
        self.work.local.resize(n, NONE);
        self.index.resize(n, NONE);
    }
}

/// Eliminates `order` (variable slots, each of dimension `dims[slot]`) with `factors`,
/// which must involve only those variables. Returns the new cliques, children before
/// parents, with `parent` and `children` as indices into the returned list (`NONE` for
/// roots). On return `scratch.position` still holds the ordering's positions; the caller
/// clears them with [`clear_positions`].
pub(crate) fn eliminate(
    order: &[usize],
    dims: &[usize],
    factors: &[&HessianFactor],
    scratch: &mut Scratch,
) -> Result<Vec<Clique>, Indeterminate> {
    let n = order.len();
    for (p, &v) in order.iter().enumerate() {
        scratch.position[v] = p;
    }
    let position = &scratch.position;
    // Each factor goes to its first variable (flat lists by position).
    let mut assigned_start = vec![0; n + 1];
    let firsts: Vec<usize> = factors
        .iter()
        .map(|f| f.vars.iter().map(|&v| position[v]).min().unwrap_or(0))
        .collect();
    for &p in &firsts {
        assigned_start[p + 1] += 1;
    }
    for p in 0..n {
        assigned_start[p + 1] += assigned_start[p];
    }
    let mut cursor = assigned_start.clone();
    let mut assigned = vec![0; factors.len()];
    for (i, &p) in firsts.iter().enumerate() {
        assigned[cursor[p]] = i;
        cursor[p] += 1;
    }
    let assigned_to = |p: usize| &assigned[assigned_start[p]..assigned_start[p + 1]];
    // Symbolic elimination: each variable's separator is what its factors and its
    // children's separators leave once it is gone. Children are linked lists, separators
    // one flat list, so that a large top costs few allocations.
    let mut first_child = vec![NONE; n];
    let mut next_sibling = vec![NONE; n];
    let mut sep_start = Vec::with_capacity(n + 1);
    sep_start.push(0);
    let mut sep_flat: Vec<usize> = Vec::new();
    let mut s: Vec<usize> = Vec::new();
    for p in 0..n {
        s.clear();
        for &i in assigned_to(p) {
            s.extend(factors[i].vars.iter().map(|&v| position[v]));
        }
        let mut c = first_child[p];
        while c != NONE {
            s.extend_from_slice(&sep_flat[sep_start[c] + 1..sep_start[c + 1]]);
            c = next_sibling[c];
        }
        s.sort_unstable();
        s.dedup();
        s.retain(|&q| q != p);
        if let Some(&parent) = s.first() {
            next_sibling[p] = first_child[parent];
            first_child[parent] = p;
        }
        sep_flat.extend_from_slice(&s);
        sep_start.push(sep_flat.len());
    }
    let separator_of = |p: usize| &sep_flat[sep_start[p]..sep_start[p + 1]];
    let children_of = |p: usize| {
        std::iter::successors((first_child[p] != NONE).then_some(first_child[p]), |&c| {
            (next_sibling[c] != NONE).then_some(next_sibling[c])
        })
    };
    // Supernodes: a variable joins its child's clique when that child's separator is the
    // variable and its own separator, so the clique's conditional is one dense block.
    let mut clique_of = vec![NONE; n];
    let mut frontals: Vec<Vec<usize>> = Vec::new();
    for p in 0..n {
        let merge = children_of(p).find(|&q| separator_of(q).len() == separator_of(p).len() + 1);
        match merge {
            Some(q) => {
                clique_of[p] = clique_of[q];
                frontals[clique_of[q]].push(p);
            }
            None => {
                clique_of[p] = frontals.len();
                frontals.push(vec![p]);
            }
        }
    }
    // Children before parents: by the position of each clique's last frontal.
    let mut by_top: Vec<usize> = (0..frontals.len()).collect();
    by_top.sort_unstable_by_key(|&c| frontals[c][frontals[c].len() - 1]);
    let mut rank = vec![0; frontals.len()];
    for (r, &c) in by_top.iter().enumerate() {
        rank[c] = r;
    }
    let mut cliques: Vec<Clique> = Vec::with_capacity(by_top.len());
    for &c in &by_top {
        let top = frontals[c][frontals[c].len() - 1];
        let parent = separator_of(top)
            .first()
            .map_or(NONE, |&q| rank[clique_of[q]]);
        let own: Vec<usize> = frontals[c].iter().map(|&p| order[p]).collect();
        let separator: Vec<usize> = separator_of(top).iter().map(|&p| order[p]).collect();
        let child_ids: Vec<usize> = frontals[c]
            .iter()
            .flat_map(|&p| children_of(p))
            .map(|q| rank[clique_of[q]])
            .filter(|&child| child != rank[c])
            .collect();
        let mut incoming: Vec<&HessianFactor> = frontals[c]
            .iter()
            .flat_map(|&p| assigned_to(p).iter().map(|&i| factors[i]))
            .collect();
        incoming.extend(child_ids.iter().map(|&child| &cliques[child].marginal));
        let clique = eliminate_clique(own, separator, parent, dims, &incoming, &mut scratch.work)?;
        cliques.push(Clique {
            children: child_ids,
            ..clique
        });
    }
    Ok(cliques)
}

/// Resets the positions `eliminate` left set.
pub(crate) fn clear_positions(order: &[usize], scratch: &mut Scratch) {
    for &v in order {
        scratch.position[v] = NONE;
    }
}

/// Assembles the dense information of one clique from its factors and eliminates its
/// frontal variables by a partial Cholesky factorisation. Only the information's lower
/// triangle is assembled (it is symmetric), and only the marginal's is kept right.
fn eliminate_clique(
    frontals: Vec<usize>,
    separator: Vec<usize>,
    parent: usize,
    dims: &[usize],
    factors: &[&HessianFactor],
    work: &mut Work,
) -> Result<Clique, Indeterminate> {
    let layout = offsets(frontals.iter().chain(&separator).map(|&v| dims[v]));
    for (k, &v) in frontals.iter().chain(&separator).enumerate() {
        work.local[v] = layout[k];
    }
    let (nf, n) = (layout[frontals.len()], layout[layout.len() - 1]);
    let (h, g) = (&mut work.information, &mut work.linear);
    // Only the lower triangle is read, so only it is cleared.
    if h.len() < n * n {
        h.resize(n * n, 0.0);
    }
    for j in 0..n {
        h[j * n + j..(j + 1) * n].fill(0.0);
    }
    g.clear();
    g.resize(n, 0.0);
    for f in factors {
        runs_of(f, dims, &work.local, &mut work.runs);
        add_factor(f, &work.runs, h, n, g);
    }
    for &v in frontals.iter().chain(&separator) {
        work.local[v] = NONE;
    }
    if work.cholesky.is_none() || work.cholesky_dim < nf {
        work.cholesky_dim = 2 * nf;
        work.cholesky = Some(MemBuffer::new(cholesky_in_place_scratch::<f64>(
            work.cholesky_dim,
            Par::Seq,
            Default::default(),
        )));
    }
    let stack = work.cholesky.as_mut().expect("allocated above");
    let mut d: Vec<f64> = g[..nf].iter().map(|x| -x).collect();
    // A pivot this small beside the block's largest diagonal is a direction no factor
    // constrains, lost to round-off rather than exactly zero.
    let scale = (0..nf).map(|i| h[i * n + i].abs()).fold(0.0, f64::max);
    let negligible = f64::EPSILON * n as f64 * scale;
    let frontal_of = |index: usize| {
        let k = layout.partition_point(|&o| o <= index) - 1;
        Indeterminate(frontals[k])
    };
    {
        // The kernels read only the lower triangle of L.
        let (mut hff, _, mut hsf, _) =
            MatMut::from_column_major_slice_mut(&mut h[..n * n], n, n).split_at_mut(nf, nf);
        cholesky_in_place(
            hff.rb_mut(),
            Default::default(),
            Par::Seq,
            MemStack::new(stack),
            Default::default(),
        )
        .map_err(
            |faer::linalg::cholesky::llt::factor::LltError::NonPositivePivot { index }| {
                frontal_of(index)
            },
        )?;
        let small = |i: usize| {
            let pivot = hff[(i, i)] * hff[(i, i)];
            pivot.is_nan() || pivot <= negligible
        };
        if let Some(i) = (0..nf).find(|&i| small(i)) {
            return Err(frontal_of(i));
        }
        // Sᵀ = H_SF L⁻ᵀ, in place of the assembled H_SF: L (Sᵀ)ᵀ = H_FS.
        solve_lower_triangular_in_place(hff.rb(), hsf.rb_mut().transpose_mut(), Par::Seq);
        solve_lower_triangular_in_place(hff.rb(), column_mut(&mut d), Par::Seq);
    }
    let mut l = Dense::block(h, n, 0..nf, 0..nf);
    for j in 0..nf {
        l.col_mut(j)[..j].fill(0.0);
    }
    let (_, _, st, hss) =
        MatMut::from_column_major_slice_mut(&mut h[..n * n], n, n).split_at_mut(nf, nf);
    // Both triangles: faer's lower-triangular product is slower at these sizes.
    matmul(
        hss,
        Accum::Add,
        st.rb(),
        st.rb().transpose(),
        -1.0,
        Par::Seq,
    );
    let mut gs = g[nf..].to_vec();
    matmul(
        column_mut(&mut gs),
        Accum::Add,
        st.rb(),
        column(&d),
        1.0,
        Par::Seq,
    );
    let st = Dense::block(h, n, nf..n, 0..nf);
    let marginal = HessianFactor {
        offsets: offsets(separator.iter().map(|&v| dims[v])),
        vars: separator.clone(),
        information: Dense::block(h, n, nf..n, nf..n),
        linear: gs,
    };
    Ok(Clique {
        frontals,
        separator,
        parent,
        children: Vec::new(),
        l,
        st,
        d,
        marginal,
    })
}

/// Variables that lie next to each other both in a factor and in the clique being
/// assembled: their blocks are added as one.
#[derive(Debug, Clone, Copy)]
struct Run {
    /// Where the run starts in the factor.
    factor: usize,
    /// Where it starts in the clique.
    clique: usize,
    /// Its length.
    len: usize,
}

/// `f`'s variables as runs, into `runs`; `local` is each variable's offset in the clique.
fn runs_of(f: &HessianFactor, dims: &[usize], local: &[usize], runs: &mut Vec<Run>) {
    runs.clear();
    for (&v, &factor) in f.vars.iter().zip(&f.offsets) {
        let clique = local[v];
        match runs.last_mut() {
            // A factor's blocks are consecutive: the clique's decide.
            Some(run) if run.clique + run.len == clique => {
                run.len += dims[v];
            }
            _ => runs.push(Run {
                factor,
                clique,
                len: dims[v],
            }),
        }
    }
}

/// Adds factor `f`, laid out in the clique as `runs`, to the lower triangle of the
/// clique's information `h` (`n` by `n`) and to its linear term `g`.
fn add_factor(f: &HessianFactor, runs: &[Run], h: &mut [f64], n: usize, g: &mut [f64]) {
    for a in runs {
        add(
            &mut g[a.clique..a.clique + a.len],
            &f.linear[a.factor..a.factor + a.len],
        );
        for b in runs.iter().filter(|b| b.clique <= a.clique) {
            for j in 0..b.len {
                // In a run's own block, the lower triangle only.
                let first = if a.clique == b.clique { j } else { 0 };
                let column = (b.clique + j) * n;
                let to = &mut h[column + a.clique + first..column + a.clique + a.len];
                if a.factor >= b.factor {
                    add(
                        to,
                        &f.information.col(b.factor + j)[a.factor + first..a.factor + a.len],
                    );
                } else {
                    // Below the clique's diagonal, above the factor's: read its transpose.
                    for (i, t) in to.iter_mut().enumerate() {
                        *t += f.information.col(a.factor + i)[b.factor + j];
                    }
                }
            }
        }
    }
}

/// Eliminates `frontals` from `factors` (which involve only them and `rest`) and returns
/// what is left on `rest`: the factors' marginal.
pub(crate) fn marginal_of(
    frontals: Vec<usize>,
    rest: Vec<usize>,
    dims: &[usize],
    factors: &[&HessianFactor],
    scratch: &mut Scratch,
) -> Result<HessianFactor, Indeterminate> {
    eliminate_clique(frontals, rest, NONE, dims, factors, &mut scratch.work).map(|c| c.marginal)
}

impl Clique {
    /// Drops the first `count` frontals, `p(F₁, F₂ | S) → p(F₂ | S)`: the conditional's last
    /// rows are `F₂`'s alone, and its marginal on the separator is unchanged.
    pub fn drop_leading_frontals(&mut self, count: usize, dims: &[usize]) {
        let rows: usize = self.frontals[..count].iter().map(|&v| dims[v]).sum();
        let (nf, ns) = (self.l.nrows(), self.st.nrows());
        self.l = self.l.sub(rows..nf, rows..nf);
        self.st = self.st.sub(0..ns, rows..nf);
        self.d.drain(..rows);
        self.frontals.drain(..count);
    }

    /// The frontal variables' step given the separator's, `δ_F = L⁻ᵀ (d - S δ_S)`, into
    /// `step`. (By hand: the blocks are a few rows, too small for a kernel call to pay.)
    pub fn solve(&self, delta: &[DVector<f64>], step: &mut Vec<f64>) {
        // `step` holds δ_S after the frontals' rows while they are solved.
        step.clear();
        step.extend_from_slice(&self.d);
        let nf = step.len();
        for &v in &self.separator {
            step.extend_from_slice(delta[v].as_slice());
        }
        let (step_f, delta_s) = step.split_at_mut(nf);
        if !delta_s.is_empty() {
            for (r, column) in step_f
                .iter_mut()
                .zip(self.st.as_slice().chunks_exact(delta_s.len()))
            {
                *r -= column
                    .iter()
                    .zip(&*delta_s)
                    .map(|(s, x)| s * x)
                    .sum::<f64>();
            }
        }
        step.truncate(nf);
        // Lᵀ x = rhs, from the last row up; column i of L holds row i of Lᵀ.
        for (i, column) in self.l.as_slice().chunks_exact(nf).enumerate().rev() {
            let below: f64 = column[i + 1..]
                .iter()
                .zip(&step[i + 1..])
                .map(|(l, x)| l * x)
                .sum();
            step[i] = (step[i] - below) / column[i];
        }
    }

    /// The covariance of the frontals, and between them and other variables `V`, given
    /// the separator's covariance `sigma_ss` and its covariance with `V`, `sigma_sv`:
    /// `Σ_FF = L⁻ᵀL⁻¹ + W Σ_SS Wᵀ`, `Σ_FV = −W Σ_SV`, with `W = L⁻ᵀ S`.
    pub fn frontal_covariance(
        &self,
        sigma_ss: &Mat<f64>,
        sigma_sv: &Mat<f64>,
    ) -> (Mat<f64>, Mat<f64>) {
        let nf = self.l.nrows();
        let mut l_inv = Mat::<f64>::identity(nf, nf);
        solve_lower_triangular_in_place(self.l.as_ref(), l_inv.as_mut(), Par::Seq);
        let mut w = self.st.as_ref().transpose().to_owned();
        solve_upper_triangular_in_place(self.l.as_ref().transpose(), w.as_mut(), Par::Seq);
        let mut ff = Mat::<f64>::zeros(nf, nf);
        matmul(
            ff.as_mut(),
            Accum::Replace,
            l_inv.transpose(),
            l_inv.as_ref(),
            1.0,
            Par::Seq,
        );
        let mut fs = Mat::<f64>::zeros(nf, sigma_ss.ncols());
        matmul(
            fs.as_mut(),
            Accum::Replace,
            w.as_ref(),
            sigma_ss.as_ref(),
            1.0,
            Par::Seq,
        );
        matmul(
            ff.as_mut(),
            Accum::Add,
            fs.as_ref(),
            w.as_ref().transpose(),
            1.0,
            Par::Seq,
        );
        let mut fv = Mat::<f64>::zeros(nf, sigma_sv.ncols());
        matmul(
            fv.as_mut(),
            Accum::Replace,
            w.as_ref(),
            sigma_sv.as_ref(),
            -1.0,
            Par::Seq,
        );
        (ff, fv)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `H` (3 × 3, SPD) and `g` over variables 0 (two entries) and 1 (one), as a factor whose
    /// blocks are laid out in `vars` order, with its upper triangle made stale.
    fn factor(vars: Vec<usize>) -> HessianFactor {
        let h = [[4.0, 1.0, 0.5], [1.0, 3.0, -0.7], [0.5, -0.7, 2.0]];
        let g = [0.3, -1.2, 0.8];
        // Entries of variable 0 first, or of variable 1 first.
        let at: Vec<usize> = if vars == [0, 1] {
            vec![0, 1, 2]
        } else {
            vec![1, 2, 0]
        };
        let mut information = vec![0.0; 9];
        for (i, &ai) in at.iter().enumerate() {
            for (j, &aj) in at.iter().enumerate() {
                information[aj * 3 + ai] = if ai >= aj { h[i][j] } else { f64::NAN };
            }
        }
        let mut linear = vec![0.0; 3];
        for (i, &ai) in at.iter().enumerate() {
            linear[ai] = g[i];
        }
        let offsets = if vars == [0, 1] {
            vec![0, 2, 3]
        } else {
            vec![0, 1, 3]
        };
        HessianFactor {
            vars,
            offsets,
            information: Dense::from_column_major(3, 3, information),
            linear,
        }
    }

    #[test]
    fn a_factor_laid_out_otherwise_than_its_clique_is_read_from_its_lower_triangle() {
        let dims = [2, 1];
        let eliminated = |f: &HessianFactor| {
            let mut scratch = Scratch::default();
            scratch.grow(2);
            eliminate_clique(vec![0], vec![1], NONE, &dims, &[f], &mut scratch.work).unwrap()
        };
        let (natural, reversed) = (
            eliminated(&factor(vec![0, 1])),
            eliminated(&factor(vec![1, 0])),
        );
        assert_eq!(natural.l, reversed.l);
        assert_eq!(natural.st, reversed.st);
        assert_eq!(natural.d, reversed.d);
        assert_eq!(natural.marginal.linear, reversed.marginal.linear);
        assert_eq!(natural.marginal.entry(0, 0), reversed.marginal.entry(0, 0));
        assert!(natural.l.as_slice().iter().all(|x| x.is_finite()));
    }
}

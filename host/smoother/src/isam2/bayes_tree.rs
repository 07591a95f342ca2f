//! The Bayes tree: cliques of frontal variables, each a Gaussian conditional on its
//! separator, eliminated multifrontally with dense faer kernels.

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::llt::factor::{cholesky_in_place, cholesky_in_place_scratch};
use faer::linalg::matmul::matmul;
use faer::linalg::triangular_solve::{
    solve_lower_triangular_in_place, solve_upper_triangular_in_place,
};
use faer::prelude::{Reborrow, ReborrowMut};
use faer::{Accum, Col, Mat, Par};
use nalgebra::DVector;

use super::hessian::{offsets, HessianFactor};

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
    pub l: Mat<f64>,
    /// `L⁻¹ H_FS`.
    pub s: Mat<f64>,
    /// `-L⁻¹ g_F`.
    pub d: Col<f64>,
    /// This clique's subtree marginalised onto its separator: what a re-elimination above
    /// it takes in place of the subtree (GTSAM's cached factor).
    pub marginal: HessianFactor,
}

/// The variables a clique was eliminated with could not be: its frontal block is not
/// positive definite, so the named variable (slot) is unconstrained in some direction.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Indeterminate(pub usize);

/// Scratch sized to the number of variables, reused across updates.
#[derive(Debug, Default)]
pub(crate) struct Scratch {
    /// Position of each variable in the current ordering, or `NONE`.
    pub position: Vec<usize>,
    /// Offset of each variable in the clique being assembled.
    local: Vec<usize>,
}

impl Scratch {
    /// Makes room for `n` variables.
    pub fn grow(&mut self, n: usize) {
        self.position.resize(n, NONE);
        self.local.resize(n, NONE);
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
    // Symbolic elimination: each factor goes to its first variable; each variable's
    // separator is what its factors and its children's separators leave once it is gone.
    let mut assigned: Vec<Vec<usize>> = vec![Vec::new(); n];
    for (i, f) in factors.iter().enumerate() {
        let first = f.vars.iter().map(|&v| position[v]).min().unwrap_or(0);
        assigned[first].push(i);
    }
    let mut pending: Vec<Vec<usize>> = vec![Vec::new(); n];
    let mut separators: Vec<Vec<usize>> = Vec::with_capacity(n);
    let mut children: Vec<Vec<usize>> = vec![Vec::new(); n];
    for p in 0..n {
        let mut s = std::mem::take(&mut pending[p]);
        for &i in &assigned[p] {
            s.extend(factors[i].vars.iter().map(|&v| position[v]));
        }
        s.sort_unstable();
        s.dedup();
        s.retain(|&q| q != p);
        if let Some(&parent) = s.first() {
            pending[parent].extend_from_slice(&s[1..]);
            children[parent].push(p);
        }
        separators.push(s);
    }
    // Supernodes: a variable joins its child's clique when that child's separator is the
    // variable and its own separator, so the clique's conditional is one dense block.
    let mut clique_of = vec![NONE; n];
    let mut frontals: Vec<Vec<usize>> = Vec::new();
    for p in 0..n {
        let merge = children[p]
            .iter()
            .find(|&&q| separators[q].len() == separators[p].len() + 1);
        match merge {
            Some(&q) => {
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
        let parent = separators[top]
            .first()
            .map_or(NONE, |&q| rank[clique_of[q]]);
        let own: Vec<usize> = frontals[c].iter().map(|&p| order[p]).collect();
        let separator: Vec<usize> = separators[top].iter().map(|&p| order[p]).collect();
        let child_ids: Vec<usize> = frontals[c]
            .iter()
            .flat_map(|&p| children[p].iter())
            .map(|&q| rank[clique_of[q]])
            .filter(|&child| child != rank[c])
            .collect();
        let mut incoming: Vec<&HessianFactor> = frontals[c]
            .iter()
            .flat_map(|&p| assigned[p].iter().map(|&i| factors[i]))
            .collect();
        incoming.extend(child_ids.iter().map(|&child| &cliques[child].marginal));
        let clique = eliminate_clique(own, separator, parent, dims, &incoming, &mut scratch.local)?;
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
/// frontal variables by a partial Cholesky factorisation.
fn eliminate_clique(
    frontals: Vec<usize>,
    separator: Vec<usize>,
    parent: usize,
    dims: &[usize],
    factors: &[&HessianFactor],
    local: &mut [usize],
) -> Result<Clique, Indeterminate> {
    let layout = offsets(frontals.iter().chain(&separator).map(|&v| dims[v]));
    for (k, &v) in frontals.iter().chain(&separator).enumerate() {
        local[v] = layout[k];
    }
    let (nf, n) = (layout[frontals.len()], layout[layout.len() - 1]);
    let mut h = Mat::<f64>::zeros(n, n);
    let mut g = Col::<f64>::zeros(n);
    for f in factors {
        for (a, &va) in f.vars.iter().enumerate() {
            let (fa, da, la) = (f.offsets[a], dims[va], local[va]);
            for i in 0..da {
                g[la + i] += f.linear[fa + i];
            }
            for (b, &vb) in f.vars.iter().enumerate() {
                let (fb, db, lb) = (f.offsets[b], dims[vb], local[vb]);
                for j in 0..db {
                    for i in 0..da {
                        h[(la + i, lb + j)] += f.information[(fa + i, fb + j)];
                    }
                }
            }
        }
    }
    for &v in frontals.iter().chain(&separator) {
        local[v] = NONE;
    }
    let (mut hff, mut hfs, _, mut hss) = h.as_mut().split_at_mut(nf, nf);
    let mut buffer = MemBuffer::new(cholesky_in_place_scratch::<f64>(
        nf,
        Par::Seq,
        Default::default(),
    ));
    cholesky_in_place(
        hff.rb_mut(),
        Default::default(),
        Par::Seq,
        MemStack::new(&mut buffer),
        Default::default(),
    )
    .map_err(
        |faer::linalg::cholesky::llt::factor::LltError::NonPositivePivot { index }| {
            let k = layout.partition_point(|&o| o <= index) - 1;
            Indeterminate(frontals[k])
        },
    )?;
    let l = Mat::from_fn(nf, nf, |i, j| if i >= j { hff[(i, j)] } else { 0.0 });
    solve_lower_triangular_in_place(l.as_ref(), hfs.rb_mut(), Par::Seq);
    let mut d = Col::from_fn(nf, |i| -g[i]);
    solve_lower_triangular_in_place(l.as_ref(), d.as_mat_mut(), Par::Seq);
    let s = hfs.to_owned();
    matmul(
        hss.rb_mut(),
        Accum::Add,
        s.transpose(),
        s.as_ref(),
        -1.0,
        Par::Seq,
    );
    let mut gs = Col::from_fn(n - nf, |i| g[nf + i]);
    matmul(
        gs.as_mat_mut(),
        Accum::Add,
        s.transpose(),
        d.as_mat(),
        1.0,
        Par::Seq,
    );
    let marginal = HessianFactor {
        offsets: offsets(separator.iter().map(|&v| dims[v])),
        vars: separator.clone(),
        information: hss.to_owned(),
        linear: gs,
    };
    Ok(Clique {
        frontals,
        separator,
        parent,
        children: Vec::new(),
        l,
        s,
        d,
        marginal,
    })
}

impl Clique {
    /// The frontal variables' step given the separator's: `δ_F = L⁻ᵀ (d - S δ_S)`.
    pub fn solve(&self, delta: &[DVector<f64>]) -> Col<f64> {
        let mut rhs = self.d.clone();
        let mut k = 0;
        for &v in &self.separator {
            for (j, x) in delta[v].iter().enumerate() {
                for i in 0..rhs.nrows() {
                    rhs[i] -= self.s[(i, k + j)] * x;
                }
            }
            k += delta[v].len();
        }
        solve_upper_triangular_in_place(self.l.transpose(), rhs.as_mat_mut(), Par::Seq);
        rhs
    }

    /// The joint covariance of `[frontals, separator]` given the separator's covariance
    /// `sigma_ss`: `Σ_FS = -W Σ_SS`, `Σ_FF = L⁻ᵀL⁻¹ + W Σ_SS Wᵀ` with `W = L⁻ᵀ S`.
    pub fn joint_covariance(&self, sigma_ss: &Mat<f64>) -> Mat<f64> {
        let nf = self.l.nrows();
        let ns = sigma_ss.nrows();
        let mut l_inv = Mat::<f64>::identity(nf, nf);
        solve_lower_triangular_in_place(self.l.as_ref(), l_inv.as_mut(), Par::Seq);
        let mut w = self.s.clone();
        solve_upper_triangular_in_place(self.l.transpose(), w.as_mut(), Par::Seq);
        let mut joint = Mat::<f64>::zeros(nf + ns, nf + ns);
        {
            let (mut ff, mut fs, mut sf, mut ss) = joint.as_mut().split_at_mut(nf, nf);
            matmul(
                ff.rb_mut(),
                Accum::Replace,
                l_inv.transpose(),
                l_inv.as_ref(),
                1.0,
                Par::Seq,
            );
            matmul(
                fs.rb_mut(),
                Accum::Replace,
                w.as_ref(),
                sigma_ss.as_ref(),
                -1.0,
                Par::Seq,
            );
            matmul(
                ff.rb_mut(),
                Accum::Add,
                fs.rb(),
                w.transpose(),
                -1.0,
                Par::Seq,
            );
            sf.copy_from(fs.rb().transpose());
            ss.copy_from(sigma_ss.as_ref());
        }
        joint
    }
}

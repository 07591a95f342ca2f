//! Marginalisation (as GTSAM's `marginalizeLeaves`): variables leave the smoother, and what
//! their factors said about the rest stays behind as [`MarginalFactor`]s.
//!
//! Variables at the bottom of the Bayes tree leave cheaply: their cliques are dropped (a
//! conditional integrates to one), and a clique that keeps some frontals drops the rows of
//! the leaving ones. The tree above is untouched, since it was eliminated from exactly the
//! marginal that stays. Variables higher up are first sunk to the bottom by re-eliminating
//! the part of the tree that holds them with them ordered first.

use super::bayes_tree::{marginal_of, Indeterminate, NONE};
use super::hessian::HessianFactor;
use super::{live, Isam2, Isam2Error};
use crate::factors::MarginalFactor;
use crate::values::Key;

/// What one marginalisation did.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct MarginalizationReport {
    /// Variables marginalised.
    pub variables: usize,
    /// Factors on them, removed.
    pub factors_removed: usize,
    /// Marginal factors left on the variables that stay.
    pub marginal_factors: usize,
    /// Variables re-eliminated to bring the leaving ones to the bottom of the tree (0 when
    /// they were there already).
    pub reeliminated: usize,
}

/// A clique that keeps some of its frontals: the leading `leaving` go, and `marginal` is
/// what their factors leave on the rest.
struct Trim {
    clique: usize,
    leaving: usize,
    marginal: HessianFactor,
}

impl Isam2 {
    /// Marginalises `keys` out of the smoother: they and every factor on them are removed,
    /// and the Gaussian those factors put on the remaining variables stays as
    /// [`MarginalFactor`]s, fixed at the linearisation point, as GTSAM (made at the latest
    /// estimate instead, they did worse on the IMU chain: `docs/smoother.md`). The estimate
    /// of what remains does not change. On error nothing is marginalised.
    pub fn marginalize(&mut self, keys: &[Key]) -> Result<MarginalizationReport, Isam2Error> {
        // The tree changes below; the step is brought up to date on the tree it was for.
        self.update_delta();
        let mut leaving = vec![false; self.keys.len()];
        for key in keys {
            let &v = self
                .slots
                .get(key)
                .ok_or(Isam2Error::UnknownVariable(*key))?;
            leaving[v] = true;
        }
        let reeliminated = if self.at_the_bottom(&leaving) {
            0
        } else {
            self.sink(&leaving)?
        };
        let (kept, trims) = self.marginals(&leaving)?;
        let marginals: Vec<HessianFactor> = kept
            .into_iter()
            .chain(trims.iter().map(|t| t.marginal.clone()))
            .collect();
        self.drop_cliques(&leaving, &trims);
        let dead_factor: Vec<bool> = self
            .factor_vars
            .iter()
            .map(|vars| vars.iter().any(|&v| leaving[v]))
            .collect();
        let body_velocities: Vec<(Key, Key)> = (0..self.factors.len())
            .filter(|&f| dead_factor[f])
            .flat_map(|f| self.factors[f].body_velocities())
            .collect();
        let new_factors: Vec<MarginalFactor> = marginals
            .iter()
            .filter_map(|m| self.marginal_factor(m, &body_velocities))
            .collect();
        let report = MarginalizationReport {
            variables: leaving.iter().filter(|&&g| g).count(),
            factors_removed: dead_factor.iter().filter(|&&d| d).count(),
            marginal_factors: new_factors.len(),
            reeliminated,
        };
        self.compact(&leaving, &dead_factor);
        for factor in new_factors {
            self.push_factor(Box::new(factor));
        }
        Ok(report)
    }

    /// The distinct cliques that hold a leaving variable.
    fn cliques_of(&self, leaving: &[bool]) -> Vec<usize> {
        let mut cliques: Vec<usize> = (0..leaving.len())
            .filter(|&v| leaving[v])
            .map(|v| self.var_clique[v])
            .collect();
        cliques.sort_unstable();
        cliques.dedup();
        cliques
    }

    /// True when every variable of `c`'s subtree leaves.
    fn subtree_leaves(&self, c: usize, leaving: &[bool]) -> bool {
        let clique = self.clique(c);
        clique.frontals.iter().all(|&v| leaving[v])
            && clique
                .children
                .iter()
                .all(|&ch| self.subtree_leaves(ch, leaving))
    }

    /// True when the leaving variables can go without re-elimination: in each clique that
    /// holds one they are its first frontals, and a child that depends on one leaves whole.
    fn at_the_bottom(&self, leaving: &[bool]) -> bool {
        self.cliques_of(leaving).into_iter().all(|c| {
            let clique = self.clique(c);
            let first = clique.frontals.iter().take_while(|&&v| leaving[v]).count();
            clique.frontals[first..].iter().all(|&v| !leaving[v])
                && clique.children.iter().all(|&ch| {
                    !self.clique(ch).separator.iter().any(|&v| leaving[v])
                        || self.subtree_leaves(ch, leaving)
                })
        })
    }

    /// Re-eliminates the cliques that hold leaving variables (their subtrees too, which may
    /// hold them in their separators) and the paths to the roots, the leaving variables
    /// ordered first, so that they end at the bottom. Returns how many were re-eliminated.
    fn sink(&mut self, leaving: &[bool]) -> Result<usize, Isam2Error> {
        let first: Vec<usize> = (0..leaving.len()).filter(|&v| leaving[v]).collect();
        let mut marked = first.clone();
        let mut stack = self.cliques_of(leaving);
        while let Some(c) = stack.pop() {
            let clique = self.clique(c);
            marked.extend_from_slice(&clique.frontals);
            stack.extend_from_slice(&clique.children);
        }
        let nothing_new = self.checkpoint();
        Ok(self
            .reeliminate(&nothing_new, &marked, &first, &[], 0, &[])?
            .reeliminated)
    }

    /// What the leaving variables' factors leave on the rest: the cached marginal of each
    /// wholly leaving subtree under a clique that stays, and the trims of the cliques that
    /// keep some frontals.
    fn marginals(
        &mut self,
        leaving: &[bool],
    ) -> Result<(Vec<HessianFactor>, Vec<Trim>), Isam2Error> {
        let mut kept = Vec::new();
        let mut trims = Vec::new();
        for c in self.cliques_of(leaving) {
            let clique = self.clique(c);
            if clique.frontals.iter().all(|&v| leaving[v]) {
                let parent = clique.parent;
                // Under a clique that leaves too, the parent's marginal holds this one.
                if parent == NONE || !leaving[self.clique(parent).frontals[0]] {
                    kept.push(clique.marginal.clone());
                }
            } else {
                trims.push(self.trim(c, leaving)?);
            }
        }
        Ok((kept, trims))
    }

    /// Eliminates clique `c`'s leading leaving frontals from their own factors (those in
    /// the clique's scope) and the marginals of its wholly leaving children.
    fn trim(&mut self, c: usize, leaving: &[bool]) -> Result<Trim, Isam2Error> {
        let clique = self.clique(c);
        let count = clique.frontals.iter().take_while(|&&v| leaving[v]).count();
        let frontals = clique.frontals[..count].to_vec();
        let scope: Vec<usize> = clique
            .frontals
            .iter()
            .chain(&clique.separator)
            .copied()
            .collect();
        let mut own: Vec<usize> = frontals
            .iter()
            .flat_map(|&v| self.var_factors[v].iter().copied())
            .filter(|&f| self.factor_vars[f].iter().all(|v| scope.contains(v)))
            .collect();
        own.sort_unstable();
        own.dedup();
        for &f in &own {
            self.linearize(f)?;
        }
        let leaving_children: Vec<usize> = self
            .clique(c)
            .children
            .iter()
            .copied()
            .filter(|&ch| self.subtree_leaves(ch, leaving))
            .collect();
        let pool: Vec<&HessianFactor> = own
            .iter()
            .filter_map(|&f| self.linear[f].as_ref())
            .chain(
                leaving_children
                    .iter()
                    .map(|&ch| &live(&self.cliques, ch).marginal),
            )
            .collect();
        let rest: Vec<usize> = scope[count..]
            .iter()
            .copied()
            .filter(|v| pool.iter().any(|f| f.vars.contains(v)))
            .collect();
        let marginal = marginal_of(frontals, rest, &self.dims, &pool, &mut self.scratch)
            .map_err(|Indeterminate(v)| Isam2Error::Indeterminate(self.keys[v]))?;
        Ok(Trim {
            clique: c,
            leaving: count,
            marginal,
        })
    }

    /// Drops the wholly leaving cliques and the leaving rows of the trimmed ones.
    fn drop_cliques(&mut self, leaving: &[bool], trims: &[Trim]) {
        for trim in trims {
            self.cliques[trim.clique]
                .as_mut()
                .expect("a live clique")
                .drop_leading_frontals(trim.leaving, &self.dims);
        }
        for c in self.cliques_of(leaving) {
            if self.clique(c).frontals.iter().any(|&v| !leaving[v]) {
                continue;
            }
            let parent = self.clique(c).parent;
            if parent == NONE {
                self.roots.retain(|&r| r != c);
            } else if let Some(p) = self.cliques[parent].as_mut() {
                p.children.retain(|&ch| ch != c);
            }
            self.cliques[c] = None;
            self.free.push(c);
        }
    }

    /// A marginal on slots as a factor on keys, fixed at theta.
    fn marginal_factor(
        &self,
        marginal: &HessianFactor,
        body_velocities: &[(Key, Key)],
    ) -> Option<MarginalFactor> {
        let n = marginal.linear.len();
        if n == 0 {
            return None;
        }
        let information = nalgebra::DMatrix::from_fn(n, n, |i, j| marginal.entry(i, j));
        let linear = nalgebra::DVector::from_column_slice(&marginal.linear);
        let keys: Vec<Key> = marginal.vars.iter().map(|&v| self.keys[v]).collect();
        let origins = keys
            .iter()
            .map(|&k| {
                self.theta
                    .get_dyn(k)
                    .expect("a variable has a value")
                    .clone_dyn()
            })
            .collect();
        MarginalFactor::from_information(keys, origins, information, &linear, body_velocities)
    }
}

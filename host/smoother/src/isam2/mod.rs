//! iSAM2 (Kaess et al. 2012): incremental smoothing on a Bayes tree.
//!
//! Each [`Isam2::update`] adds factors and variables, relinearises the variables whose step
//! has grown past a per-type threshold (every `relinearize_skip` updates), removes the top
//! of the tree that the new factors and relinearised variables touch, re-eliminates just
//! that top (its variables with the new ones ordered last, the untouched subtrees below it
//! standing in by their cached marginal factors). The step is back-substituted lazily, as
//! GTSAM's `getDelta`: when an estimate is asked for or a relinearisation check needs it,
//! and then only where the solution changes by more than the wildfire threshold since the
//! last back-substitution (the cliques re-eliminated meanwhile, and below them). The
//! estimate is the linearisation point moved by the current step, as GTSAM's
//! `calculateEstimate`.

mod bayes_tree;
mod dense;
mod flags;
mod hessian;
mod marginalize;
mod ordering;

use std::any::{Any, TypeId};
use std::cell::RefCell;
use std::collections::{BTreeMap, HashMap};

use faer::Mat;
use nalgebra::{DMatrix, DVector};

use crate::factors::{checked_information, Factor, FactorError, Unusable};
use crate::graph::FactorGraph;
use crate::imu::ImuBias;
use crate::values::{Key, Values};
use crate::variables::{AnyVariable, Variable};
use bayes_tree::{clear_positions, eliminate, Clique, Indeterminate, Scratch, NONE};
use flags::Flags;
use hessian::HessianFactor;
pub use marginalize::MarginalizationReport;

/// Why an update was refused. The smoother is left as it was before the update.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Isam2Error {
    /// A new value's key is already a variable.
    #[error("variable {0} already exists")]
    DuplicateVariable(Key),
    /// A value, error or Jacobian is NaN or infinite.
    #[error("variable {0} is not finite (its value, or a factor's error or Jacobian on it)")]
    NotFinite(Key),
    /// A factor names a variable that has no value.
    #[error("a factor names variable {0}, which has no value")]
    MissingValue(Key),
    /// A new variable that no factor constrains.
    #[error("indeterminate system: no factor constrains variable {0}")]
    Unconstrained(Key),
    /// Elimination met a direction nothing constrains (a missing prior, say).
    #[error("indeterminate system: variable {0} is unconstrained in some direction (is a prior missing?)")]
    Indeterminate(Key),
    /// A factor could not be evaluated or linearised.
    #[error(transparent)]
    Factor(#[from] FactorError),
    /// A query names a variable the smoother does not have.
    #[error("variable {0} is not in the smoother")]
    UnknownVariable(Key),
    /// A removal names a factor the smoother does not have.
    #[error("factor {} is not in the smoother", .0 .0)]
    UnknownFactor(FactorId),
}

/// A factor's handle in the smoother: given in order as factors are added (an update's
/// factors take consecutive ids from [`UpdateReport::first_factor`]) and kept while others
/// are removed or marginalised.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct FactorId(pub u64);

/// Relinearisation thresholds per variable type: a variable is relinearised when any
/// component of its step exceeds its type's threshold (tangent units: rad, m, m/s). GTSAM
/// keys them by a key's character; here they are keyed by the variable's type.
#[derive(Debug, Clone, PartialEq)]
pub struct RelinearizationThresholds {
    /// For every type not given its own.
    pub default: f64,
    /// The types given their own: the type's name (for `Debug`) and its threshold.
    by_type: BTreeMap<TypeId, (&'static str, f64)>,
}

impl RelinearizationThresholds {
    /// One threshold for every type.
    pub fn all(threshold: f64) -> Self {
        Self {
            default: threshold,
            by_type: BTreeMap::new(),
        }
    }

    /// The same, but `threshold` for the variables of type `V` (replacing any it had).
    pub fn with<V: Variable>(mut self, threshold: f64) -> Self {
        self.by_type.insert(TypeId::of::<V>(), (V::NAME, threshold));
        self
    }

    /// The threshold of `v`'s type.
    pub fn of(&self, v: &dyn AnyVariable) -> f64 {
        let own = self.by_type.get(&Any::type_id(v.as_any()));
        own.map_or(self.default, |&(_, threshold)| threshold)
    }
}

/// iSAM2's settings (GTSAM's defaults).
#[derive(Debug, Clone, PartialEq)]
pub struct Isam2Params {
    /// When a variable is relinearised.
    pub relinearize_threshold: RelinearizationThresholds,
    /// Relinearisation is checked every this many updates.
    pub relinearize_skip: usize,
    /// Back-substitution stops descending where the step changes by less than this.
    pub wildfire_threshold: f64,
}

impl Isam2Params {
    /// Tight relinearisation, every update, for IMU chains (the localizer's): with GTSAM's
    /// defaults (0.1, every 10th update) the simulated drive of `benches/long_run` fails at
    /// 34 s, its update refused as indeterminate (`--gtsam-defaults`).
    pub fn for_imu_chains() -> Self {
        Self {
            relinearize_skip: 1,
            relinearize_threshold: RelinearizationThresholds::all(0.01).with::<ImuBias>(0.001),
            ..Self::default()
        }
    }
}

impl Default for Isam2Params {
    fn default() -> Self {
        Self {
            relinearize_threshold: RelinearizationThresholds::all(0.1),
            relinearize_skip: 10,
            wildfire_threshold: 0.001,
        }
    }
}

impl From<Unusable> for Isam2Error {
    fn from(e: Unusable) -> Self {
        match e {
            Unusable::Factor(e) => Isam2Error::Factor(e),
            Unusable::NotFinite(key) => Isam2Error::NotFinite(key),
        }
    }
}

/// What one update did.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct UpdateReport {
    /// Variables relinearised.
    pub relinearized: usize,
    /// Variables re-eliminated (the top of the tree plus the new ones).
    pub reeliminated: usize,
    /// Cliques of the tree after the update.
    pub cliques: usize,
    /// The relinearisation due in this update was skipped: at the moved points the system
    /// was indeterminate, so the update went on at the old ones.
    pub relinearization_skipped: bool,
    /// The id of the first factor the update added; the others follow in their order.
    pub first_factor: FactorId,
}

/// The incremental smoother.
pub struct Isam2 {
    params: Isam2Params,
    /// Linearisation point.
    theta: Values,
    /// Variable slots: key, dimension, current step, factors, clique.
    keys: Vec<Key>,
    slots: HashMap<Key, usize>,
    dims: Vec<usize>,
    relinearize_threshold: Vec<f64>,
    step: RefCell<Step>,
    var_factors: Vec<Vec<usize>>,
    var_clique: Vec<usize>,
    /// Factors, their variables (slots), and their linearisation at `theta` when current.
    factors: Vec<Box<dyn Factor>>,
    factor_ids: Vec<FactorId>,
    next_factor_id: u64,
    factor_vars: Vec<Vec<usize>>,
    linear: Vec<Option<HessianFactor>>,
    /// The Bayes tree: an arena of cliques, its free slots and roots.
    cliques: Vec<Option<Clique>>,
    free: Vec<usize>,
    roots: Vec<usize>,
    updates: usize,
    scratch: Scratch,
    // Kept between updates (each use clears what it marked): cliques taken down, factors
    // gathered.
    removed: Flags,
    seen: Flags,
}

/// The current step and what its back-substitution still owes: the cliques re-eliminated
/// since it was last brought up to date. In a cell, so that the estimates, asked for
/// through `&self`, bring it up to date first (as GTSAM's `getDelta`).
#[derive(Default)]
struct Step {
    /// Per variable slot.
    delta: Vec<DVector<f64>>,
    /// Cliques made anew since the last back-substitution.
    replaced: Flags,
    /// Variables whose step changed, during a back-substitution.
    changed: Flags,
    /// Variables whose step reached their relinearisation threshold when it was written:
    /// the only ones a relinearisation check need look at.
    over_threshold: Flags,
}

/// Which variables an update relinearises.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Relinearize {
    /// None (between the `relinearize_skip` checks).
    None,
    /// Those whose step passed their type's threshold.
    OverThreshold,
    /// Every one whose step is not zero.
    All,
}

/// What an update must undo if it fails.
struct Checkpoint {
    variables: usize,
    factors: usize,
    next_factor_id: u64,
}

impl Isam2 {
    /// An empty smoother.
    pub fn new(params: Isam2Params) -> Self {
        Self {
            params,
            theta: Values::new(),
            keys: Vec::new(),
            slots: HashMap::new(),
            dims: Vec::new(),
            relinearize_threshold: Vec::new(),
            step: RefCell::default(),
            var_factors: Vec::new(),
            var_clique: Vec::new(),
            factors: Vec::new(),
            factor_ids: Vec::new(),
            next_factor_id: 0,
            factor_vars: Vec::new(),
            linear: Vec::new(),
            cliques: Vec::new(),
            free: Vec::new(),
            roots: Vec::new(),
            updates: 0,
            scratch: Scratch::default(),
            removed: Flags::default(),
            seen: Flags::default(),
        }
    }

    /// Adds `factors` and the initial values of the variables they introduce, and
    /// re-eliminates what they touch; the estimate follows when it is asked for. On error
    /// the smoother holds what it held before.
    pub fn update(
        &mut self,
        factors: FactorGraph,
        values: Values,
    ) -> Result<UpdateReport, Isam2Error> {
        self.check(&factors, &values)?;
        let checkpoint = self.add(factors, values);
        // As GTSAM counts: the 10th, 20th, … update relinearises (with a skip of 10).
        let relinearize = if (self.updates + 1) % self.params.relinearize_skip.max(1) == 0 {
            Relinearize::OverThreshold
        } else {
            Relinearize::None
        };
        let report = self.finish_update(checkpoint, relinearize)?;
        self.updates += 1;
        Ok(report)
    }

    /// Relinearises every variable whose step is not zero and re-eliminates the cliques
    /// that hold them and their ancestors (after an update, nearly the whole tree): one
    /// Gauss-Newton iteration. After the last measurement, a few of these take the estimate
    /// to the batch optimum. It does not count as an update for `relinearize_skip`.
    pub fn relinearize_all(&mut self) -> Result<UpdateReport, Isam2Error> {
        let checkpoint = self.add(FactorGraph::new(), Values::new());
        self.finish_update(checkpoint, Relinearize::All)
    }

    fn finish_update(
        &mut self,
        checkpoint: Checkpoint,
        relinearize: Relinearize,
    ) -> Result<UpdateReport, Isam2Error> {
        let result = match self.recalculate(&checkpoint, relinearize) {
            // A Jacobian can lose rank at a moved point (a rotation error near pi, a robust
            // kernel's weight gone to zero): the new factors still go in, linearised where
            // the old ones were, rather than the whole update being refused, and every later
            // one with it, since the same variables would move again.
            Err(Isam2Error::Indeterminate(_)) if relinearize != Relinearize::None => self
                .recalculate(&checkpoint, Relinearize::None)
                .map(|report| UpdateReport {
                    relinearization_skipped: true,
                    ..report
                }),
            other => other,
        };
        result.inspect_err(|_| self.rollback(checkpoint))
    }

    /// Refuses bad input before anything changes.
    fn check(&self, factors: &FactorGraph, values: &Values) -> Result<(), Isam2Error> {
        for (key, value) in values.iter() {
            if self.slots.contains_key(&key) {
                return Err(Isam2Error::DuplicateVariable(key));
            }
            if !value.is_finite_dyn() {
                return Err(Isam2Error::NotFinite(key));
            }
        }
        for f in factors.factors() {
            for &key in f.keys() {
                if !self.slots.contains_key(&key) && !values.contains(key) {
                    return Err(Isam2Error::MissingValue(key));
                }
            }
        }
        let constrained: std::collections::HashSet<Key> = factors
            .factors()
            .iter()
            .flat_map(|f| f.keys().iter().copied())
            .collect();
        for (key, _) in values.iter() {
            if !constrained.contains(&key) {
                return Err(Isam2Error::Unconstrained(key));
            }
        }
        Ok(())
    }

    /// Appends the new variables and factors (linearised later, when eliminated).
    fn add(&mut self, factors: FactorGraph, values: Values) -> Checkpoint {
        let checkpoint = self.checkpoint();
        for (key, value) in values {
            self.slots.insert(key, self.keys.len());
            self.keys.push(key);
            self.dims.push(value.dim());
            self.relinearize_threshold
                .push(self.params.relinearize_threshold.of(value.as_ref()));
            self.step.get_mut().delta.push(DVector::zeros(value.dim()));
            self.var_factors.push(Vec::new());
            self.var_clique.push(NONE);
            self.theta.insert_dyn(key, value);
        }
        for factor in factors.into_factors() {
            self.push_factor(factor);
        }
        self.scratch.grow(self.keys.len());
        checkpoint
    }

    /// Where an update starts: what a failed one truncates back to.
    fn checkpoint(&self) -> Checkpoint {
        Checkpoint {
            variables: self.keys.len(),
            factors: self.factors.len(),
            next_factor_id: self.next_factor_id,
        }
    }

    /// Appends a factor on variables the smoother has (linearised when eliminated).
    fn push_factor(&mut self, factor: Box<dyn Factor>) {
        let id = self.factors.len();
        let vars: Vec<usize> = factor.keys().iter().map(|k| self.slots[k]).collect();
        for &v in &vars {
            self.var_factors[v].push(id);
        }
        self.factor_vars.push(vars);
        self.factors.push(factor);
        self.factor_ids.push(FactorId(self.next_factor_id));
        self.next_factor_id += 1;
        self.linear.push(None);
    }

    /// Undoes a failed update.
    fn rollback(&mut self, checkpoint: Checkpoint) {
        for key in self.keys.drain(checkpoint.variables..) {
            self.slots.remove(&key);
            self.theta.remove(key);
        }
        self.dims.truncate(checkpoint.variables);
        self.relinearize_threshold.truncate(checkpoint.variables);
        self.step.get_mut().delta.truncate(checkpoint.variables);
        self.var_factors.truncate(checkpoint.variables);
        self.var_clique.truncate(checkpoint.variables);
        for list in &mut self.var_factors {
            while list.last().is_some_and(|&f| f >= checkpoint.factors) {
                list.pop();
            }
        }
        self.factors.truncate(checkpoint.factors);
        self.factor_vars.truncate(checkpoint.factors);
        self.factor_ids.truncate(checkpoint.factors);
        self.next_factor_id = checkpoint.next_factor_id;
        self.linear.truncate(checkpoint.factors);
    }

    /// Relinearises and re-eliminates the affected top; the step follows when it is asked
    /// for.
    fn recalculate(
        &mut self,
        checkpoint: &Checkpoint,
        relinearize: Relinearize,
    ) -> Result<UpdateReport, Isam2Error> {
        // The new factors' variables are ordered last.
        let last: Vec<usize> = self.factor_vars[checkpoint.factors..]
            .iter()
            .flatten()
            .copied()
            .collect();
        let mut marked = last.clone();
        // Fluid relinearisation: the variables whose step outgrew the threshold, and every
        // variable sharing a factor with one, are re-eliminated.
        let mut relinearized = Vec::new();
        if relinearize != Relinearize::None {
            self.update_delta();
            let step = self.step.get_mut();
            debug_assert!(
                (0..checkpoint.variables).all(|v| step.over_threshold.contains(v)
                    || !reaches(&step.delta[v], self.relinearize_threshold[v])),
                "a step that reached its threshold went unmarked"
            );
            let candidates: Vec<usize> = match relinearize {
                Relinearize::All => (0..checkpoint.variables).collect(),
                _ => step.over_threshold.marked().to_vec(),
            };
            step.over_threshold.clear();
            for v in candidates.into_iter().filter(|&v| v < checkpoint.variables) {
                let threshold = match relinearize {
                    Relinearize::All => 0.0,
                    _ => self.relinearize_threshold[v],
                };
                if reaches(&step.delta[v], threshold) {
                    relinearized.push(v);
                }
            }
        }
        let undo = self.move_to_estimate(&relinearized, &mut marked);
        let result = self.reeliminate(checkpoint, &marked, &[], &last, relinearized.len(), &[]);
        if result.is_err() {
            self.restore(undo);
        }
        result
    }

    /// Relinearises `vars` at their estimates and marks every variable that shares a factor
    /// with one (into `marked`, repeats allowed). Returns what [`Isam2::restore`] needs to
    /// undo it.
    fn move_to_estimate(
        &mut self,
        vars: &[usize],
        marked: &mut Vec<usize>,
    ) -> Vec<(usize, Box<dyn AnyVariable>, DVector<f64>)> {
        let mut undo = Vec::with_capacity(vars.len());
        for &v in vars {
            let value = self.theta.get_dyn(self.keys[v]).expect("slot has a value");
            let step = &mut self.step.get_mut().delta[v];
            let moved = value.retract_dyn(step.as_slice());
            let delta = std::mem::replace(step, DVector::zeros(self.dims[v]));
            let value = self.theta.insert_dyn(self.keys[v], moved);
            undo.push((v, value.expect("slot has a value"), delta));
            for &f in &self.var_factors[v] {
                self.linear[f] = None;
                marked.extend_from_slice(&self.factor_vars[f]);
            }
        }
        undo
    }

    /// Puts back the linearisation points and steps a failed re-elimination moved.
    fn restore(&mut self, undo: Vec<(usize, Box<dyn AnyVariable>, DVector<f64>)>) {
        for (v, value, delta) in undo {
            self.theta.insert_dyn(self.keys[v], value);
            let step = self.step.get_mut();
            step.delta[v] = delta;
            // It was over its threshold, and is again.
            step.over_threshold.mark(v);
            for &f in &self.var_factors[v] {
                self.linear[f] = None;
            }
        }
    }

    /// Re-eliminates the cliques holding the `marked` variables (repeats allowed) and the
    /// paths to their roots, with the new variables since `checkpoint`; in the new order
    /// the variables `first` come first and `last` last. `excluded` factors are left out.
    fn reeliminate(
        &mut self,
        checkpoint: &Checkpoint,
        marked: &[usize],
        first: &[usize],
        last: &[usize],
        relinearized: usize,
        excluded: &[usize],
    ) -> Result<UpdateReport, Isam2Error> {
        // The top: every clique holding a marked variable, and the path to its root (taken
        // in the variables' order, so that the same marks give the same tree).
        let mut marked = marked.to_vec();
        marked.sort_unstable();
        marked.dedup();
        let mut removed = Vec::new();
        for &v in marked.iter().filter(|&&v| v < checkpoint.variables) {
            let mut c = self.var_clique[v];
            while c != NONE && self.removed.mark(c) {
                removed.push(c);
                c = self.clique(c).parent;
            }
        }
        let mut affected: Vec<usize> = removed
            .iter()
            .flat_map(|&c| self.clique(c).frontals.iter().copied())
            .chain(checkpoint.variables..self.keys.len())
            .collect();
        affected.sort_unstable();
        // Each affected variable's place in `affected`; `NONE` for the rest.
        for (i, &v) in affected.iter().enumerate() {
            self.scratch.index[v] = i;
        }
        let orphans: Vec<usize> = removed
            .iter()
            .flat_map(|&c| self.clique(c).children.iter().copied())
            .filter(|&c| !self.removed.contains(c))
            .collect();
        // The factors wholly inside the top, linearised at theta, less those being removed.
        let mut inside = Vec::new();
        for &f in excluded {
            self.seen.mark(f);
        }
        for &v in &affected {
            for &f in &self.var_factors[v] {
                let within = self.factor_vars[f]
                    .iter()
                    .all(|&u| self.scratch.index[u] != NONE);
                if within && self.seen.mark(f) {
                    inside.push(f);
                }
            }
        }
        self.seen.clear();
        if let Err(e) = inside.iter().try_for_each(|&f| self.linearize(f)) {
            for &v in &affected {
                self.scratch.index[v] = NONE;
            }
            self.removed.clear();
            return Err(e);
        }
        let mut groups = vec![1u8; affected.len()];
        for (vars, group) in [(first, 0u8), (last, 2u8)] {
            for &v in vars {
                if let Some(&i) = self.scratch.index.get(v).filter(|&&i| i != NONE) {
                    groups[i] = group;
                }
            }
        }
        let pool: Vec<&HessianFactor> = inside
            .iter()
            .filter_map(|&f| self.linear[f].as_ref())
            .chain(orphans.iter().map(|&c| &live(&self.cliques, c).marginal))
            .collect();
        // Order the top (`first` first, `last` last) and eliminate it.
        let mut local_vars = Vec::new();
        let mut starts = vec![0];
        for f in &pool {
            local_vars.extend(f.vars.iter().map(|&v| self.scratch.index[v]));
            starts.push(local_vars.len());
        }
        for &v in &affected {
            self.scratch.index[v] = NONE;
        }
        let order: Vec<usize> =
            ordering::constrained_minimum_degree(affected.len(), &local_vars, &starts, &groups)
                .into_iter()
                .map(|i| affected[i])
                .collect();
        let eliminated = eliminate(&order, &self.dims, &pool, &mut self.scratch);
        let new_cliques = match eliminated {
            Ok(c) => c,
            Err(Indeterminate(v)) => {
                clear_positions(&order, &mut self.scratch);
                self.removed.clear();
                return Err(Isam2Error::Indeterminate(self.keys[v]));
            }
        };
        drop(pool);
        // Commit: the new top replaces the old; orphans hang from the clique of their
        // separator's first-eliminated variable.
        let orphan_parents: Vec<usize> = orphans
            .iter()
            .map(|&c| {
                let sep = &self.clique(c).separator;
                *sep.iter()
                    .min_by_key(|&&v| self.scratch.position[v])
                    .expect("an orphan has a separator")
            })
            .collect();
        clear_positions(&order, &mut self.scratch);
        for &c in &removed {
            self.cliques[c] = None;
            self.free.push(c);
        }
        let removed_flags = &self.removed;
        self.roots.retain(|&r| !removed_flags.contains(r));
        self.removed.clear();
        let ids: Vec<usize> = new_cliques.iter().map(|_| self.allocate()).collect();
        for (clique, &id) in new_cliques.into_iter().zip(&ids) {
            for &v in &clique.frontals {
                self.var_clique[v] = id;
            }
            let parent = if clique.parent == NONE {
                NONE
            } else {
                ids[clique.parent]
            };
            if parent == NONE {
                self.roots.push(id);
            }
            let children = clique.children.iter().map(|&c| ids[c]).collect();
            self.step.get_mut().replaced.mark(id);
            self.cliques[id] = Some(Clique {
                parent,
                children,
                ..clique
            });
        }
        for (&orphan, &v) in orphans.iter().zip(&orphan_parents) {
            let parent = self.var_clique[v];
            self.clique_mut(orphan).parent = parent;
            self.clique_mut(parent).children.push(orphan);
        }
        Ok(UpdateReport {
            relinearized,
            reeliminated: order.len(),
            cliques: self.cliques.len() - self.free.len(),
            relinearization_skipped: false,
            first_factor: FactorId(checkpoint.next_factor_id),
        })
    }

    /// Removes the factors `ids` and re-eliminates the part of the tree they were in (as
    /// GTSAM's `removeFactorIndices`): a loop closure found false after all, say. A
    /// removal that would leave a variable unconstrained is refused, and then nothing
    /// changes.
    pub fn remove_factors(&mut self, ids: &[FactorId]) -> Result<UpdateReport, Isam2Error> {
        let mut gone = Vec::with_capacity(ids.len());
        for &id in ids {
            let f = self
                .factor_ids
                .binary_search(&id)
                .map_err(|_| Isam2Error::UnknownFactor(id))?;
            gone.push(f);
        }
        gone.sort_unstable();
        gone.dedup();
        let n = self.keys.len();
        let marked: Vec<usize> = gone
            .iter()
            .flat_map(|&f| self.factor_vars[f].iter().copied())
            .collect();
        let nothing_new = self.checkpoint();
        let report = self.reeliminate(&nothing_new, &marked, &[], &[], 0, &gone)?;
        let mut dead_factor = vec![false; self.factors.len()];
        for &f in &gone {
            dead_factor[f] = true;
        }
        self.compact(&vec![false; n], &dead_factor);
        Ok(report)
    }

    /// Linearises factor `f` at theta, unless its linearisation there is kept.
    fn linearize(&mut self, f: usize) -> Result<(), Isam2Error> {
        if self.linear[f].is_some() {
            return Ok(());
        }
        let form = checked_information(self.factors[f].as_ref(), &self.theta)?;
        self.linear[f] = Some(HessianFactor::from_form(form, self.factor_vars[f].clone()));
        Ok(())
    }

    /// Removes the dead variables and factors, renumbering the slots of the rest, so that
    /// memory follows what the smoother holds. The dead must no longer be in the tree.
    fn compact(&mut self, dead_var: &[bool], dead_factor: &[bool]) {
        let renumber = |dead: &[bool]| {
            let mut next = 0;
            dead.iter()
                .map(|&d| {
                    let id = if d { NONE } else { next };
                    next += usize::from(!d);
                    id
                })
                .collect::<Vec<usize>>()
        };
        let (var, factor) = (renumber(dead_var), renumber(dead_factor));
        let alive = |v: &usize| *v != NONE;
        for (v, key) in self.keys.iter().enumerate() {
            if dead_var[v] {
                self.slots.remove(key);
                self.theta.remove(*key);
            }
        }
        retain_by(&mut self.keys, dead_var);
        retain_by(&mut self.dims, dead_var);
        retain_by(&mut self.relinearize_threshold, dead_var);
        let step = self.step.get_mut();
        retain_by(&mut step.delta, dead_var);
        // The marks are by slot: made again over the renumbered ones.
        step.over_threshold.clear();
        for (v, d) in step.delta.iter().enumerate() {
            if reaches(d, self.relinearize_threshold[v]) {
                step.over_threshold.mark(v);
            }
        }
        retain_by(&mut self.var_clique, dead_var);
        retain_by(&mut self.var_factors, dead_var);
        for list in &mut self.var_factors {
            *list = list.iter().map(|&f| factor[f]).filter(alive).collect();
        }
        for (slot, key) in self.keys.iter().enumerate() {
            self.slots.insert(*key, slot);
        }
        retain_by(&mut self.factors, dead_factor);
        retain_by(&mut self.factor_ids, dead_factor);
        retain_by(&mut self.factor_vars, dead_factor);
        retain_by(&mut self.linear, dead_factor);
        let renumbered = |vars: &mut Vec<usize>| vars.iter_mut().for_each(|v| *v = var[*v]);
        for vars in &mut self.factor_vars {
            renumbered(vars);
        }
        for linear in self.linear.iter_mut().flatten() {
            renumbered(&mut linear.vars);
        }
        for clique in self.cliques.iter_mut().flatten() {
            renumbered(&mut clique.frontals);
            renumbered(&mut clique.separator);
            renumbered(&mut clique.marginal.vars);
        }
    }

    fn allocate(&mut self) -> usize {
        match self.free.pop() {
            Some(id) => id,
            None => {
                self.cliques.push(None);
                self.cliques.len() - 1
            }
        }
    }

    fn clique(&self, c: usize) -> &Clique {
        live(&self.cliques, c)
    }

    fn clique_mut(&mut self, c: usize) -> &mut Clique {
        self.cliques[c].as_mut().expect("a live clique")
    }

    /// Brings the step up to date by wildfire back-substitution, as GTSAM's
    /// `optimizeWildfire`: a clique's step is recomputed where it was re-eliminated since
    /// the last back-substitution or a separator variable changed; a step that moved by
    /// less than the threshold is kept as it was and does not propagate, so the descent
    /// stops where the solution no longer changes. Returns how many cliques were
    /// recomputed. The estimates call it; a caller need not.
    pub fn update_delta(&self) -> usize {
        let mut step_state = self.step.borrow_mut();
        let Step {
            delta,
            replaced,
            changed,
            over_threshold,
        } = &mut *step_state;
        if replaced.is_empty() {
            return 0;
        }
        let threshold = self.params.wildfire_threshold;
        let mut stack = self.roots.clone();
        let mut count = 0;
        let mut step = Vec::new();
        while let Some(c) = stack.pop() {
            let clique = live(&self.cliques, c);
            let is_replaced = replaced.contains(c);
            if !is_replaced && !clique.separator.iter().any(|&v| changed.contains(v)) {
                continue;
            }
            count += 1;
            clique.solve(delta, &mut step);
            let mut k = 0;
            let moved = clique.frontals.iter().any(|&v| {
                let d = &delta[v];
                let far = (0..d.len()).any(|i| (d[i] - step[k + i]).abs() >= threshold);
                k += d.len();
                far
            });
            if is_replaced || moved {
                for &v in &clique.frontals {
                    changed.mark(v);
                }
                write_step(&clique.frontals, &step, delta);
                for &v in &clique.frontals {
                    if reaches(&delta[v], self.relinearize_threshold[v]) {
                        over_threshold.mark(v);
                    }
                }
            }
            stack.extend_from_slice(&clique.children);
        }
        changed.clear();
        replaced.clear();
        count
    }

    /// The current estimate: the linearisation point moved by the current step.
    pub fn calculate_estimate(&self) -> Values {
        self.update_delta();
        self.retracted(&self.step.borrow().delta)
    }

    /// The linearisation point moved by `delta`.
    fn retracted(&self, delta: &[DVector<f64>]) -> Values {
        let mut out = Values::new();
        for (key, value) in self.theta.iter() {
            out.insert_dyn(key, value.retract_dyn(delta[self.slots[&key]].as_slice()));
        }
        out
    }

    /// One variable's current estimate; `None` when the smoother has no such variable or
    /// it is not a `V`.
    pub fn estimate<V: Variable>(&self, key: Key) -> Option<V> {
        self.estimate_dyn(key)?.downcast().copied()
    }

    /// One variable's current estimate, of whatever type.
    pub fn estimate_dyn(&self, key: Key) -> Option<Box<dyn AnyVariable>> {
        let &v = self.slots.get(&key)?;
        self.update_delta();
        let value = self.theta.get_dyn(key).expect("slot has a value");
        Some(value.retract_dyn(self.step.borrow().delta[v].as_slice()))
    }

    /// The estimate with the step back-substituted through the whole tree (no wildfire),
    /// as GTSAM's `calculateBestEstimate`.
    pub fn calculate_best_estimate(&self) -> Values {
        let mut delta = self.step.borrow().delta.clone();
        let mut stack = self.roots.clone();
        let mut step = Vec::new();
        while let Some(c) = stack.pop() {
            let clique = self.clique(c);
            clique.solve(&delta, &mut step);
            write_step(&clique.frontals, &step, &mut delta);
            stack.extend_from_slice(&clique.children);
        }
        self.retracted(&delta)
    }

    /// The marginal covariance of one variable in its tangent space at the linearisation
    /// point, from the Bayes tree: the covariance is propagated from the root down the path
    /// to the variable's clique, so variables near the root (the recent ones) are cheap.
    pub fn marginal_covariance(&self, key: Key) -> Result<DMatrix<f64>, Isam2Error> {
        self.joint_marginal_covariance(&[key])
    }

    /// The joint marginal covariance of `keys`, stacked in their order, each in its tangent
    /// space at the linearisation point: the covariance is propagated from the roots down
    /// the paths to the variables' cliques (as GTSAM's `jointMarginalCovariance`), so that
    /// how two poses move together is known, not only how each moves.
    pub fn joint_marginal_covariance(&self, keys: &[Key]) -> Result<DMatrix<f64>, Isam2Error> {
        let targets: Vec<usize> = keys
            .iter()
            .map(|k| {
                self.slots
                    .get(k)
                    .copied()
                    .ok_or(Isam2Error::UnknownVariable(*k))
            })
            .collect::<Result<_, _>>()?;
        // The cliques on the paths from the roots down to the targets' cliques.
        let mut wanted = std::collections::HashSet::new();
        for &t in &targets {
            let mut c = self.var_clique[t];
            while c != NONE && wanted.insert(c) {
                c = self.clique(c).parent;
            }
        }
        let mut joint = Joint::default();
        for &root in &self.roots {
            if wanted.contains(&root) {
                self.descend(root, &wanted, &targets, &[], &mut joint);
            }
        }
        let at = crate::linear::offsets(joint.vars.iter().map(|&v| self.dims[v]));
        let place = |t: usize| {
            let k = joint
                .vars
                .iter()
                .position(|&u| u == t)
                .expect("a target is kept");
            (at[k], self.dims[t])
        };
        let starts = crate::linear::offsets(targets.iter().map(|&t| self.dims[t]));
        let n = starts[starts.len() - 1];
        let mut out = DMatrix::zeros(n, n);
        for (a, &ta) in targets.iter().enumerate() {
            let (ia, da) = place(ta);
            for (b, &tb) in targets.iter().enumerate() {
                let (ib, db) = place(tb);
                for i in 0..da {
                    for j in 0..db {
                        out[(starts[a] + i, starts[b] + j)] = joint.covariance[(ia + i, ib + j)];
                    }
                }
            }
        }
        Ok(out)
    }

    /// Adds clique `c`'s frontals to `joint` (which holds its separator), goes down the
    /// wanted children, and keeps only the targets and `keep` (what the caller still
    /// needs), so that the joint stays the size of a clique or two.
    fn descend(
        &self,
        c: usize,
        wanted: &std::collections::HashSet<usize>,
        targets: &[usize],
        keep: &[usize],
        joint: &mut Joint,
    ) {
        let clique = self.clique(c);
        let at = crate::linear::offsets(joint.vars.iter().map(|&v| self.dims[v]));
        let rows: Vec<usize> = clique
            .separator
            .iter()
            .flat_map(|s| {
                let k = joint
                    .vars
                    .iter()
                    .position(|u| u == s)
                    .expect("running intersection");
                at[k]..at[k + 1]
            })
            .collect();
        let n = at[at.len() - 1];
        let sigma_sv = Mat::<f64>::from_fn(rows.len(), n, |i, j| joint.covariance[(rows[i], j)]);
        let sigma_ss = Mat::<f64>::from_fn(rows.len(), rows.len(), |i, j| sigma_sv[(i, rows[j])]);
        let (ff, fv) = clique.frontal_covariance(&sigma_ss, &sigma_sv);
        let nf = ff.nrows();
        joint.covariance = Mat::from_fn(nf + n, nf + n, |i, j| match (i < nf, j < nf) {
            (true, true) => ff[(i, j)],
            (true, false) => fv[(i, j - nf)],
            (false, true) => fv[(j, i - nf)],
            (false, false) => joint.covariance[(i - nf, j - nf)],
        });
        joint.vars = clique.frontals.iter().chain(&joint.vars).copied().collect();
        let children: Vec<usize> = clique
            .children
            .iter()
            .copied()
            .filter(|ch| wanted.contains(ch))
            .collect();
        let needed = |from: usize| -> Vec<usize> {
            let mut out = keep.to_vec();
            for &ch in &children[from..] {
                out.extend(&self.clique(ch).separator);
            }
            out
        };
        let below = needed(0);
        joint.retain(|v| targets.contains(&v) || below.contains(&v), &self.dims);
        for (i, &child) in children.iter().enumerate() {
            self.descend(child, wanted, targets, &needed(i + 1), joint);
        }
        joint.retain(|v| targets.contains(&v) || keep.contains(&v), &self.dims);
    }

    /// Number of variables.
    pub fn len(&self) -> usize {
        self.keys.len()
    }

    /// True when there is no variable.
    pub fn is_empty(&self) -> bool {
        self.keys.is_empty()
    }

    /// Number of factors.
    pub fn factor_count(&self) -> usize {
        self.factors.len()
    }

    /// Number of cliques in the Bayes tree.
    pub fn clique_count(&self) -> usize {
        self.cliques.len() - self.free.len()
    }
}

/// A joint covariance over some variables (slots), stacked in their order.
struct Joint {
    vars: Vec<usize>,
    covariance: Mat<f64>,
}

impl Default for Joint {
    fn default() -> Self {
        Self {
            vars: Vec::new(),
            covariance: Mat::zeros(0, 0),
        }
    }
}

impl Joint {
    /// Keeps the variables `keep` says to, in their order.
    fn retain(&mut self, keep: impl Fn(usize) -> bool, dims: &[usize]) {
        let at = crate::linear::offsets(self.vars.iter().map(|&v| dims[v]));
        let (mut vars, mut index) = (Vec::new(), Vec::new());
        for (k, &v) in self.vars.iter().enumerate() {
            if keep(v) {
                vars.push(v);
                index.extend(at[k]..at[k + 1]);
            }
        }
        self.covariance = Mat::from_fn(index.len(), index.len(), |i, j| {
            self.covariance[(index[i], index[j])]
        });
        self.vars = vars;
    }
}

/// Keeps the entries of `items` that are not `dead`.
fn retain_by<T>(items: &mut Vec<T>, dead: &[bool]) {
    let mut i = 0;
    items.retain(|_| {
        i += 1;
        !dead[i - 1]
    });
}

/// Whether a step has a component that is not zero and reaches `threshold`.
fn reaches(step: &DVector<f64>, threshold: f64) -> bool {
    step.iter().any(|&x| x != 0.0 && x.abs() >= threshold)
}

/// Writes a clique's frontal step (stacked in frontal order) into `delta`.
fn write_step(frontals: &[usize], step: &[f64], delta: &mut [DVector<f64>]) {
    let mut k = 0;
    for &v in frontals {
        let d = delta[v].len();
        delta[v].copy_from_slice(&step[k..k + d]);
        k += d;
    }
}

/// The clique at arena index `c`, which the tree links to and so must be live.
fn live(cliques: &[Option<Clique>], c: usize) -> &Clique {
    cliques[c].as_ref().expect("a live clique")
}

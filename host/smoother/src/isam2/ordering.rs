//! The elimination ordering of the re-eliminated top: minimum degree within groups, the
//! variables of the newest factors last (so that the next update's top stays small) and those
//! about to be marginalised first (so that they end at the bottom of the tree).

use std::cmp::Reverse;
use std::collections::BinaryHeap;

/// Orders `n` variables (local indices) connected by factors (factor `k`'s variables are
/// `vars[starts[k]..starts[k + 1]]`): a variable of a lower `group[v]` comes before every
/// one of a higher; within a group the variable of least degree in the elimination graph
/// goes first, ties to the lower index.
pub(crate) fn constrained_minimum_degree(
    n: usize,
    vars: &[usize],
    starts: &[usize],
    group: &[u8],
) -> Vec<usize> {
    let factors = || (0..starts.len().saturating_sub(1)).map(|k| &vars[starts[k]..starts[k + 1]]);
    // Sized first: a list grown push by push reallocates several times.
    let mut capacity = vec![0; n];
    for factor in factors() {
        for &a in factor {
            capacity[a] += factor.len() - 1;
        }
    }
    let mut adjacency: Vec<Vec<usize>> = capacity.into_iter().map(Vec::with_capacity).collect();
    for factor in factors() {
        for &a in factor {
            adjacency[a].extend(factor.iter().copied().filter(|&b| b != a));
        }
    }
    for list in &mut adjacency {
        list.sort_unstable();
        list.dedup();
    }
    let mut heap: BinaryHeap<Reverse<(u8, usize, usize)>> = (0..n)
        .map(|v| Reverse((group[v], adjacency[v].len(), v)))
        .collect();
    let mut eliminated = vec![false; n];
    // `seen[w] == stamp`: w is already in the list being extended.
    let mut seen = vec![usize::MAX; n];
    let mut order = Vec::with_capacity(n);
    while let Some(Reverse((_, degree, v))) = heap.pop() {
        if eliminated[v] || degree != adjacency[v].len() {
            continue;
        }
        eliminated[v] = true;
        order.push(v);
        // Eliminating v joins its neighbours into a clique.
        let neighbours = std::mem::take(&mut adjacency[v]);
        for &u in &neighbours {
            let list = &mut adjacency[u];
            list.retain(|&w| w != v);
            for &w in list.iter() {
                seen[w] = u;
            }
            for &w in &neighbours {
                if w != u && seen[w] != u {
                    list.push(w);
                }
            }
            heap.push(Reverse((group[u], list.len(), u)));
        }
    }
    order
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_chain_is_eliminated_from_its_ends_and_groups_keep_their_order() {
        // 0 - 1 - 2 - 3 - 4, with 4 and 3 constrained.
        let edges = [0, 1, 1, 2, 2, 3, 3, 4];
        let group = [1, 1, 1, 2, 2];
        let order = constrained_minimum_degree(5, &edges, &[0, 2, 4, 6, 8], &group);
        assert_eq!(order.len(), 5);
        assert_eq!(order[3..], [3, 4]);
        assert_eq!(order[0], 0, "the free end has degree 1");
        let group = [1, 1, 0, 1, 1];
        let order = constrained_minimum_degree(5, &edges, &[0, 2, 4, 6, 8], &group);
        assert_eq!(
            order[0], 2,
            "the first group comes first, whatever its degree"
        );
    }

    #[test]
    fn a_star_eliminates_its_leaves_before_its_hub() {
        let edges = [0, 1, 0, 2, 0, 3, 0, 4];
        let order = constrained_minimum_degree(5, &edges, &[0, 2, 4, 6, 8], &[1; 5]);
        assert_eq!(order[..3], [1, 2, 3]);
        // Once three leaves are gone the hub and the last leaf tie at degree 1.
        assert_eq!(order[3], 0);
    }
}

//! Flags over slots (variables, factors, cliques) kept between updates: a use marks what it
//! needs and clears what it marked, so that an update costs what it touches, not the size
//! of the problem.

/// A set of indices, as flags that grow on demand.
#[derive(Debug, Default)]
pub(crate) struct Flags {
    on: Vec<bool>,
    marked: Vec<usize>,
}

impl Flags {
    /// Marks `i`; true if it was not marked yet.
    pub fn mark(&mut self, i: usize) -> bool {
        if i >= self.on.len() {
            self.on.resize(i + 1, false);
        }
        let new = !self.on[i];
        if new {
            self.on[i] = true;
            self.marked.push(i);
        }
        new
    }

    /// True when `i` is marked.
    pub fn contains(&self, i: usize) -> bool {
        self.on.get(i).copied().unwrap_or(false)
    }

    /// What is marked, in the order it was.
    pub fn marked(&self) -> &[usize] {
        &self.marked
    }

    /// True when nothing is marked.
    pub fn is_empty(&self) -> bool {
        self.marked.is_empty()
    }

    /// Unmarks everything, at the cost of what was marked.
    pub fn clear(&mut self) {
        for &i in &self.marked {
            self.on[i] = false;
        }
        self.marked.clear();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn marks_are_counted_once_and_cleared_for_the_next_use() {
        let mut flags = Flags::default();
        assert!(flags.mark(7));
        assert!(!flags.mark(7));
        assert!(flags.mark(2));
        assert!(flags.contains(7) && flags.contains(2) && !flags.contains(3));
        assert!(!flags.contains(1000));
        assert!(!flags.is_empty());
        assert_eq!(flags.marked(), [7, 2]);
        flags.clear();
        assert!(flags.is_empty());
        assert!(!flags.contains(7) && !flags.contains(2));
        assert!(flags.mark(7));
    }
}

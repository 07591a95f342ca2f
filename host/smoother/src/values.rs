//! Keys and the values they name.

use std::collections::BTreeMap;
use std::fmt;

use crate::variables::{AnyVariable, Variable};

/// A variable's name: GTSAM's layout, a character in the top byte and an index below it
/// (`x17` is pose 17), or a bare number (g2o's vertex ids).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Key(pub u64);

const INDEX_BITS: u32 = 56;

impl Key {
    /// The key `c i`, as GTSAM's `Symbol(c, i)`.
    pub fn symbol(c: char, index: u64) -> Key {
        Key((u64::from(c as u8) << INDEX_BITS) | (index & ((1 << INDEX_BITS) - 1)))
    }

    /// The index part.
    pub fn index(&self) -> u64 {
        self.0 & ((1 << INDEX_BITS) - 1)
    }
}

impl fmt::Display for Key {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let c = (self.0 >> INDEX_BITS) as u8;
        if c.is_ascii_alphabetic() {
            write!(f, "{}{}", c as char, self.index())
        } else {
            write!(f, "{}", self.0)
        }
    }
}

/// The current estimate of every variable, in key order, each of any [`Variable`] type.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Values {
    map: BTreeMap<Key, Box<dyn AnyVariable>>,
}

impl Values {
    /// No values.
    pub fn new() -> Self {
        Self::default()
    }

    /// Sets `key`'s value; returns the previous one.
    pub fn insert<V: Variable>(&mut self, key: Key, value: V) -> Option<Box<dyn AnyVariable>> {
        self.insert_dyn(key, Box::new(value))
    }

    /// Sets `key`'s value, of a type known only at run time; returns the previous one.
    pub fn insert_dyn(
        &mut self,
        key: Key,
        value: Box<dyn AnyVariable>,
    ) -> Option<Box<dyn AnyVariable>> {
        self.map.insert(key, value)
    }

    /// Removes `key`; returns its value.
    pub fn remove(&mut self, key: Key) -> Option<Box<dyn AnyVariable>> {
        self.map.remove(&key)
    }

    /// `key`'s value when it is a `V`.
    pub fn get<V: Variable>(&self, key: Key) -> Option<&V> {
        self.get_dyn(key)?.downcast()
    }

    /// `key`'s value, of whatever type.
    pub fn get_dyn(&self, key: Key) -> Option<&dyn AnyVariable> {
        self.map.get(&key).map(|v| v.as_ref())
    }

    /// Number of variables.
    pub fn len(&self) -> usize {
        self.map.len()
    }

    /// True when empty.
    pub fn is_empty(&self) -> bool {
        self.map.is_empty()
    }

    /// Keys and values in key order.
    pub fn iter(&self) -> impl Iterator<Item = (Key, &dyn AnyVariable)> {
        self.map.iter().map(|(k, v)| (*k, v.as_ref()))
    }

    /// Moves in every value of `other`, replacing any of the same key.
    pub fn extend(&mut self, other: Values) {
        self.map.extend(other.map);
    }

    /// True when `key` has a value.
    pub fn contains(&self, key: Key) -> bool {
        self.map.contains_key(&key)
    }
}

impl IntoIterator for Values {
    type Item = (Key, Box<dyn AnyVariable>);
    type IntoIter = std::collections::btree_map::IntoIter<Key, Box<dyn AnyVariable>>;

    /// Keys and values in key order, moved out.
    fn into_iter(self) -> Self::IntoIter {
        self.map.into_iter()
    }
}

//! Fixed-capacity scene graphs: objects (state, attributes, optional action) and directed
//! relations (receiver, sender, relation attributes). Capacity is a const generic.

use crate::error::{Error, Result};
use crate::part::Part;

/// Largest per-object state a graph can hold (box pushing uses 6).
pub const MAX_STATE: usize = 8;
/// Largest per-object attribute vector.
pub const MAX_ATTR: usize = 8;
/// Largest per-object action vector.
pub const MAX_ACTION: usize = 4;
/// Largest relation attribute vector.
pub const MAX_REL_ATTR: usize = 4;

/// Feature lengths of a graph's objects and relations.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct GraphDims {
    /// Per-object attributes (e.g. cradle: `[ball, anchor]`).
    pub attr: usize,
    /// Per-object state (e.g. `[x, y, vx, vy]`).
    pub state: usize,
    /// Per-object action (e.g. rope impulse `[ix, iy]`); 0 if none.
    pub action: usize,
    /// Per-relation attributes (e.g. rope one-hot relation type).
    pub rel_attr: usize,
}

impl GraphDims {
    fn check(&self) -> Result<()> {
        let lim = [
            ("attr", self.attr, MAX_ATTR),
            ("state", self.state, MAX_STATE),
            ("action", self.action, MAX_ACTION),
            ("relation attr", self.rel_attr, MAX_REL_ATTR),
        ];
        for (what, v, max) in lim {
            if v > max {
                return Err(Error::GraphDims {
                    what,
                    expected: max,
                    found: v,
                });
            }
        }
        Ok(())
    }
}

/// A graph of at most `N` objects and `R` relations, in statically sized memory.
///
/// Every relation index is checked when it is added, so inference can gather by index
/// without re-validating. Objects cannot be removed individually; [`Graph::clear`] resets.
#[derive(Clone)]
pub struct Graph<const N: usize, const R: usize> {
    dims: GraphDims,
    n_obj: usize,
    n_rel: usize,
    state: [[f32; MAX_STATE]; N],
    attr: [[f32; MAX_ATTR]; N],
    action: [[f32; MAX_ACTION]; N],
    receivers: [u16; R],
    senders: [u16; R],
    rel_attr: [[f32; MAX_REL_ATTR]; R],
}

fn copy_checked(dst: &mut [f32], src: &[f32], what: &'static str, len: usize) -> Result<()> {
    if src.len() != len {
        return Err(Error::GraphDims {
            what,
            expected: len,
            found: src.len(),
        });
    }
    crate::part::copy(dst, src);
    Ok(())
}

impl<const N: usize, const R: usize> Graph<N, R> {
    const CAP_OK: () = assert!(N > 0 && N <= u16::MAX as usize && R <= u32::MAX as usize);

    /// An empty graph with the given feature lengths.
    pub const fn empty(dims: GraphDims) -> Self {
        #[allow(clippy::let_unit_value)]
        let _ = Self::CAP_OK;
        Self {
            dims,
            n_obj: 0,
            n_rel: 0,
            state: [[0.0; MAX_STATE]; N],
            attr: [[0.0; MAX_ATTR]; N],
            action: [[0.0; MAX_ACTION]; N],
            receivers: [0; R],
            senders: [0; R],
            rel_attr: [[0.0; MAX_REL_ATTR]; R],
        }
    }

    /// An empty graph, checking the feature lengths against the crate limits.
    pub fn new(dims: GraphDims) -> Result<Self> {
        dims.check()?;
        Ok(Self::empty(dims))
    }

    /// Removes every object and relation, keeping the dimensions.
    pub fn clear(&mut self) {
        self.n_obj = 0;
        self.n_rel = 0;
    }

    /// Removes every relation, keeping the objects.
    pub fn clear_relations(&mut self) {
        self.n_rel = 0;
    }

    /// Feature lengths.
    pub fn dims(&self) -> GraphDims {
        self.dims
    }

    /// Number of objects.
    pub fn n_objects(&self) -> usize {
        self.n_obj
    }

    /// Number of relations.
    pub fn n_relations(&self) -> usize {
        self.n_rel
    }

    /// Adds an object; `action` may be empty when the graph has no action. Returns its index.
    pub fn add_object(&mut self, state: &[f32], attr: &[f32], action: &[f32]) -> Result<usize> {
        if self.n_obj >= N {
            return Err(Error::GraphCapacity {
                what: "objects",
                capacity: N,
            });
        }
        let i = self.n_obj;
        let d = self.dims;
        copy_checked(&mut self.state[i], state, "state", d.state)?;
        copy_checked(&mut self.attr[i], attr, "attr", d.attr)?;
        copy_checked(&mut self.action[i], action, "action", d.action)?;
        self.n_obj += 1;
        Ok(i)
    }

    /// Adds the directed relation `sender -> receiver`. Returns its index.
    pub fn add_relation(&mut self, receiver: usize, sender: usize, attr: &[f32]) -> Result<usize> {
        if self.n_rel >= R {
            return Err(Error::GraphCapacity {
                what: "relations",
                capacity: R,
            });
        }
        for index in [receiver, sender] {
            if index >= self.n_obj {
                return Err(Error::GraphNoSuchObject {
                    index,
                    count: self.n_obj,
                });
            }
        }
        let k = self.n_rel;
        copy_checked(
            &mut self.rel_attr[k],
            attr,
            "relation attr",
            self.dims.rel_attr,
        )?;
        // Both fit in u16: n_obj <= N <= u16::MAX (CAP_OK).
        self.receivers[k] = receiver as u16;
        self.senders[k] = sender as u16;
        self.n_rel += 1;
        Ok(k)
    }

    fn check_obj(&self, i: usize) -> Result<()> {
        if i >= self.n_obj {
            return Err(self.no_such_object(i));
        }
        Ok(())
    }

    fn no_such_object(&self, i: usize) -> Error {
        Error::GraphNoSuchObject {
            index: i,
            count: self.n_obj,
        }
    }

    /// Overwrites the state of object `i`.
    pub fn set_state(&mut self, i: usize, state: &[f32]) -> Result<()> {
        self.check_obj(i)?;
        let err = self.no_such_object(i);
        let row = self.state.get_mut(i).ok_or(err)?;
        copy_checked(row, state, "state", self.dims.state)
    }

    /// Overwrites the attributes of object `i`.
    pub fn set_attr(&mut self, i: usize, attr: &[f32]) -> Result<()> {
        self.check_obj(i)?;
        let err = self.no_such_object(i);
        let row = self.attr.get_mut(i).ok_or(err)?;
        copy_checked(row, attr, "attr", self.dims.attr)
    }

    /// Overwrites the action of object `i`.
    pub fn set_action(&mut self, i: usize, action: &[f32]) -> Result<()> {
        self.check_obj(i)?;
        let err = self.no_such_object(i);
        let row = self.action.get_mut(i).ok_or(err)?;
        copy_checked(row, action, "action", self.dims.action)
    }

    /// State of object `i` (length `dims().state`), or `None` if it does not exist.
    pub fn state(&self, i: usize) -> Option<&[f32]> {
        (i < self.n_obj).then(|| &self.state[i][..self.dims.state])
    }

    /// Attributes of object `i`, or `None`.
    pub fn attr(&self, i: usize) -> Option<&[f32]> {
        (i < self.n_obj).then(|| &self.attr[i][..self.dims.attr])
    }

    /// Action of object `i`, or `None`.
    pub fn action(&self, i: usize) -> Option<&[f32]> {
        (i < self.n_obj).then(|| &self.action[i][..self.dims.action])
    }

    /// `(receiver, sender)` of relation `k`, or `None`.
    pub fn relation(&self, k: usize) -> Option<(usize, usize)> {
        (k < self.n_rel).then(|| (self.receivers[k] as usize, self.senders[k] as usize))
    }

    /// Attributes of relation `k`, or `None`.
    pub fn relation_attr(&self, k: usize) -> Option<&[f32]> {
        (k < self.n_rel).then(|| &self.rel_attr[k][..self.dims.rel_attr])
    }

    pub(crate) fn receivers(&self) -> &[u16] {
        self.receivers.part(..self.n_rel)
    }

    pub(crate) fn senders(&self) -> &[u16] {
        self.senders.part(..self.n_rel)
    }

    /// Relation attributes as rows of stride [`MAX_REL_ATTR`].
    pub(crate) fn rel_attr_rows(&self) -> &[f32] {
        self.rel_attr.part(..self.n_rel).as_flattened()
    }

    pub(crate) fn state_rows(&self) -> &[[f32; MAX_STATE]] {
        self.state.part(..self.n_obj)
    }

    pub(crate) fn state_rows_mut(&mut self) -> &mut [[f32; MAX_STATE]] {
        self.state.part_mut(..self.n_obj)
    }

    pub(crate) fn attr_rows(&self) -> &[[f32; MAX_ATTR]] {
        self.attr.part(..self.n_obj)
    }

    pub(crate) fn action_rows_mut(&mut self) -> &mut [[f32; MAX_ACTION]] {
        self.action.part_mut(..self.n_obj)
    }

    pub(crate) fn attr_rows_mut(&mut self) -> &mut [[f32; MAX_ATTR]] {
        self.attr.part_mut(..self.n_obj)
    }

    pub(crate) fn action_rows(&self) -> &[[f32; MAX_ACTION]] {
        self.action.part(..self.n_obj)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    const D: GraphDims = GraphDims {
        attr: 1,
        state: 2,
        action: 0,
        rel_attr: 1,
    };

    #[test]
    fn capacity_and_indices_are_errors() {
        let mut g = Graph::<2, 1>::new(D).unwrap();
        g.add_object(&[0.0, 1.0], &[1.0], &[]).unwrap();
        assert_eq!(
            g.add_relation(0, 1, &[0.0]),
            Err(Error::GraphNoSuchObject { index: 1, count: 1 })
        );
        g.add_object(&[0.0, 1.0], &[1.0], &[]).unwrap();
        assert_eq!(
            g.add_object(&[0.0, 1.0], &[1.0], &[]),
            Err(Error::GraphCapacity {
                what: "objects",
                capacity: 2
            })
        );
        g.add_relation(0, 1, &[0.0]).unwrap();
        assert_eq!(
            g.add_relation(1, 0, &[0.0]),
            Err(Error::GraphCapacity {
                what: "relations",
                capacity: 1
            })
        );
        assert!(matches!(
            g.set_state(0, &[1.0]),
            Err(Error::GraphDims { .. })
        ));
        assert!(matches!(
            g.set_state(5, &[1.0, 2.0]),
            Err(Error::GraphNoSuchObject { .. })
        ));
    }

    #[test]
    fn dims_beyond_limits_are_refused() {
        let d = GraphDims {
            state: MAX_STATE + 1,
            ..D
        };
        assert!(matches!(
            Graph::<2, 1>::new(d),
            Err(Error::GraphDims { .. })
        ));
    }
}

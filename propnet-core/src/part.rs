//! Sub-slices that cannot panic.
//!
//! Every size the kernels slice by is validated once: the blob's widths at load
//! ([`crate::Model::from_blob`]), graphs as they are built, workspaces when an engine binds
//! ([`crate::Engine::new`]). Inside, a range is taken with [`Part::part`]: out of range it
//! is empty, so a violated invariant would compute less instead of panicking, and the control
//! tick has no panic path (`propnet-firmware-sim --panic-path` checks the firmware's binary).

use core::slice::SliceIndex;

/// `get(range)`, or the empty slice.
pub(crate) trait Part<T> {
    /// `&self[range]`, or `&[]` when out of range.
    fn part<R: SliceIndex<[T], Output = [T]>>(&self, range: R) -> &[T];
    /// `&mut self[range]`, or `&mut []` when out of range.
    fn part_mut<R: SliceIndex<[T], Output = [T]>>(&mut self, range: R) -> &mut [T];
}

impl<T> Part<T> for [T] {
    #[inline(always)]
    fn part<R: SliceIndex<[T], Output = [T]>>(&self, range: R) -> &[T] {
        self.get(range).unwrap_or_default()
    }
    #[inline(always)]
    fn part_mut<R: SliceIndex<[T], Output = [T]>>(&mut self, range: R) -> &mut [T] {
        self.get_mut(range).unwrap_or_default()
    }
}

/// Copies `src` into `dst` element by element, as far as both reach (`copy_from_slice`
/// panics on a length mismatch).
#[inline(always)]
pub(crate) fn copy<T: Copy>(dst: &mut [T], src: &[T]) {
    for (d, s) in dst.iter_mut().zip(src) {
        *d = *s;
    }
}

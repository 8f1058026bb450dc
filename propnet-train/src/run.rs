//! Running the core on the host: workspaces on the heap, rollouts over recorded data.

use crate::error::{HostError, Result};
use crate::scene::{BOX_N, BOX_R, CRADLE_N, CRADLE_R, ROPE_N, ROPE_R};
use propnet_core::{Engine, Graph, Model, Workspace};

/// Arena floats of the cradle workspace (the published model needs 16_280).
pub const CRADLE_F: usize = 16_384;
/// Arena floats of the rope workspace at 22 objects / 514 relations (published: 81_042).
pub const ROPE_F: usize = 81_920;
/// Arena floats of the box workspace at 20 boxes / 400 relations (published: 70_750).
pub const BOX_F: usize = 73_728;

/// A cradle-capacity workspace.
pub type CradleWorkspace = Workspace<CRADLE_N, CRADLE_R, CRADLE_F>;
/// A rope-capacity workspace.
pub type RopeWorkspace = Workspace<ROPE_N, ROPE_R, ROPE_F>;
/// A box-capacity workspace.
pub type BoxWorkspace = Workspace<BOX_N, BOX_R, BOX_F>;

/// A zeroed workspace allocated directly on the heap (large arenas would overflow a
/// thread's stack if built there first).
pub fn boxed_workspace<const N: usize, const R: usize, const F: usize>() -> Box<Workspace<N, R, F>>
{
    let layout = std::alloc::Layout::new::<Workspace<N, R, F>>();
    assert!(layout.size() > 0, "empty workspace");
    // SAFETY: `Workspace` is `repr(C)` around `[f32; F]` and all-zero bytes are a valid
    // f32 array; the pointer comes from the global allocator with this exact layout, so
    // `Box::from_raw` owns and frees it correctly.
    unsafe {
        let p = std::alloc::alloc_zeroed(layout) as *mut Workspace<N, R, F>;
        if p.is_null() {
            std::alloc::handle_alloc_error(layout);
        }
        Box::from_raw(p)
    }
}

/// The MSE a diverged rollout (one whose state the core refused as non-finite) counts as:
/// worse than any finite one, and a number JSON can hold (it has no infinity).
pub const DIVERGED_MSE: f64 = 1e30;

/// Whether `e` is a rollout's divergence: the core refused a non-finite state or output.
pub fn is_divergence(e: &crate::error::HostError) -> bool {
    matches!(
        e,
        crate::error::HostError::Core(
            propnet_core::Error::OutputNotFinite { .. }
                | propnet_core::Error::InputNotFinite { .. }
        )
    )
}

/// Position MSE of a rollout `pred` against `truth`, both `(T, n, state)` with positions in
/// the first `pos` state columns: mean over every step, object and coordinate.
pub fn position_mse(pred: &[f32], truth: &[f32], state: usize, pos: usize) -> f64 {
    let mut s = 0f64;
    let mut c = 0usize;
    for (p, t) in pred.chunks_exact(state).zip(truth.chunks_exact(state)) {
        for k in 0..pos {
            let d = p[k] as f64 - t[k] as f64;
            s += d * d;
            c += 1;
        }
    }
    s / c.max(1) as f64
}

/// Recorded per-step inputs for a rollout: `attrs` `(T or 1, n, attr)`, `actions`
/// `(T, n, action)` or empty.
pub struct Drive<'a> {
    /// Attributes per step (or one row set for all steps when `attr_per_step` is false).
    pub attrs: &'a [f32],
    /// Whether `attrs` has one set per step.
    pub attr_per_step: bool,
    /// Actions per step, or empty.
    pub actions: &'a [f32],
}

/// Sets the graph's attributes and actions for step `t` from `drive`.
pub fn apply_drive<const N: usize, const R: usize>(
    g: &mut Graph<N, R>,
    drive: &Drive<'_>,
    t: usize,
) -> Result<()> {
    let d = g.dims();
    let n = g.n_objects();
    let a0 = if drive.attr_per_step {
        t * n * d.attr
    } else {
        0
    };
    for i in 0..n {
        if d.attr > 0 {
            g.set_attr(i, &drive.attrs[a0 + i * d.attr..a0 + (i + 1) * d.attr])?;
        }
        if d.action > 0 {
            let o = (t * n + i) * d.action;
            g.set_action(i, &drive.actions[o..o + d.action])?;
        }
    }
    Ok(())
}

/// Rolls the engine out for `steps` steps from `initial` `(n, state)`; returns the
/// trajectory `(steps, n, state)` including the initial state.
pub fn rollout<const N: usize, const R: usize, const F: usize>(
    engine: &mut Engine<'_, '_, N, R, F>,
    g: &mut Graph<N, R>,
    initial: &[f32],
    drive: &Drive<'_>,
    steps: usize,
) -> Result<Vec<f32>> {
    let s = g.dims().state;
    let n = g.n_objects();
    if initial.len() != n * s {
        return Err(HostError::Input(format!(
            "initial state has {} values, graph needs {}",
            initial.len(),
            n * s
        )));
    }
    for i in 0..n {
        g.set_state(i, &initial[i * s..(i + 1) * s])?;
    }
    let mut traj = Vec::with_capacity(steps * n * s);
    traj.extend_from_slice(initial);
    for t in 0..steps.saturating_sub(1) {
        apply_drive(g, drive, t)?;
        engine.step(g)?;
        for i in 0..n {
            traj.extend_from_slice(g.state(i).unwrap_or(&[]));
        }
    }
    Ok(traj)
}

/// Binds `model` to a fresh heap workspace of the given capacities and runs `f`.
pub fn with_engine<const N: usize, const R: usize, const F: usize, T>(
    model: Model<'_>,
    f: impl FnOnce(&mut Engine<'_, '_, N, R, F>) -> Result<T>,
) -> Result<T> {
    let mut ws = boxed_workspace::<N, R, F>();
    let mut engine = Engine::new(model, &mut ws)?;
    f(&mut engine)
}

/// Mean of `v` in its order; 0 for an empty slice.
pub fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

/// Median of `v` (mean of the middle two for even lengths); NaN for an empty slice.
pub fn median(v: &[f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let mut s = v.to_vec();
    s.sort_by(|a, b| a.total_cmp(b));
    let m = s.len() / 2;
    if s.len() % 2 == 0 {
        (s[m - 1] + s[m]) / 2.0
    } else {
        s[m]
    }
}

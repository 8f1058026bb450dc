//! A long rollout's cost and its gradient with respect to the initial state and the
//! attributes in memory that does not grow with the horizon's activations *or* its states:
//! the state before every `S`-th step is kept (`C` checkpoints), and the backward pass
//! recomputes one segment of `S` states at a time from its checkpoint. A horizon of up to
//! `C × S` steps needs `C + S` stored states; `S = 1` keeps every state and recomputes
//! nothing.
//!
//! The states are the same bits as [`Planner`](super::Planner)'s (the same steps on the same
//! graphs), the stage costs are summed in the same order (last step first), and so the cost
//! and its gradient are the same bits as a planner of horizon `C × S` with a zero plan gives
//! for a graph without actions: a cradle released from rest.

use super::objective::{Objective, Relations};
use super::shooting::{backprop_step, finite_cost};
use crate::error::{Error, Result};
use crate::graph::{Graph, GraphDims, MAX_ATTR, MAX_STATE};
use crate::model::{Engine, GraphGrad};
use crate::part::{copy, Part};

/// One predicted state per object.
type State<const N: usize> = [[f32; MAX_STATE]; N];

/// Receives each state of a forward pass: the step it follows and the state.
type Observer<'o, const N: usize> = &'o mut dyn FnMut(usize, &State<N>);

/// Memory of a checkpointed rollout over at most `C × S` steps for graphs of `N` objects
/// and `R` relations: `C` checkpoints, one segment of `S` states, one working graph and its
/// gradient. Its size is fixed at compile time ([`CheckpointedRollout::BYTES`]); activations
/// live in the engine's workspace, which needs [`crate::Model::grad_arena_floats`].
///
/// Each step's graph is the initial graph's objects, attributes, actions and relations with
/// the state before that step, relations updated by the caller's [`Relations`].
#[derive(Clone)]
pub struct CheckpointedRollout<const N: usize, const R: usize, const C: usize, const S: usize> {
    /// `marks[k]`: the state before step `k S`.
    marks: [State<N>; C],
    /// The states after the steps of the segment held: `seg[j]` after step `k S + j`.
    seg: [State<N>; S],
    graph: Graph<N, R>,
    grad: GraphGrad<N, R>,
    dinit: State<N>,
    dattr: [[f32; MAX_ATTR]; N],
    /// Steps rolled out (`1..=C × S`).
    horizon: usize,
}

impl<const N: usize, const R: usize, const C: usize, const S: usize>
    CheckpointedRollout<N, R, C, S>
{
    /// Size in bytes.
    pub const BYTES: usize = core::mem::size_of::<Self>();

    /// The longest horizon: `C × S` steps.
    pub const MAX_HORIZON: usize = C * S;

    /// A rollout memory for graphs of `dims` over `C × S` steps (usable in a `static`).
    pub const fn new(dims: GraphDims) -> Self {
        Self {
            marks: [[[0.0; MAX_STATE]; N]; C],
            seg: [[[0.0; MAX_STATE]; N]; S],
            graph: Graph::empty(dims),
            grad: GraphGrad::new(),
            dinit: [[0.0; MAX_STATE]; N],
            dattr: [[0.0; MAX_ATTR]; N],
            horizon: C * S,
        }
    }

    /// The steps rolled out: `C × S` unless [`CheckpointedRollout::set_horizon`] shortened
    /// it.
    pub const fn horizon(&self) -> usize {
        self.horizon
    }

    /// Rolls out `steps` steps (clamped to `1..=C × S`) from now on; returns the horizon set.
    pub fn set_horizon(&mut self, steps: usize) -> usize {
        self.horizon = steps.clamp(1, Self::MAX_HORIZON.max(1));
        self.horizon
    }

    /// Gradient of the last [`CheckpointedRollout::cost_and_grad`] with respect to the
    /// initial states.
    pub fn initial_state_grad(&self) -> &State<N> {
        &self.dinit
    }

    /// Gradient of the last [`CheckpointedRollout::cost_and_grad`] with respect to the
    /// object attributes (summed over the steps).
    pub fn attr_grad(&self) -> &[[f32; MAX_ATTR]; N] {
        &self.dattr
    }

    /// Loads the graph of a step: `g0` with the state `before`, relations updated.
    fn load(
        graph: &mut Graph<N, R>,
        g0: &Graph<N, R>,
        before: Option<&State<N>>,
        rel: &mut impl Relations<N, R>,
    ) -> Result<()> {
        graph.clone_from(g0);
        if let Some(s) = before {
            copy(graph.state_rows_mut(), s);
        }
        rel.update(graph)
    }

    /// The state before step `t` of segment `k` (`t` in `k S .. k S + S`): the checkpoint, or
    /// the segment's previous state; `None` before step 0 (`g0`'s own state).
    fn before(&self, k: usize, t: usize) -> Option<&State<N>> {
        if t == 0 {
            None
        } else if t == k * S {
            self.marks.get(k)
        } else {
            self.seg.get(t - k * S - 1)
        }
    }

    /// Steps `from .. to` of segment `k` (forward), from the state before `from`, writing the
    /// states after them into the segment; with `observe`, each state also goes to the
    /// objective and the checkpoint of the next segment is written.
    fn run_segment<const F: usize>(
        &mut self,
        engine: &mut Engine<'_, '_, N, R, F>,
        rel: &mut impl Relations<N, R>,
        g0: &Graph<N, R>,
        k: usize,
        to: usize,
        mut observe: Option<Observer<'_, N>>,
    ) -> Result<()> {
        let n = g0.n_objects();
        for t in k * S..to {
            let before = self.before(k, t).copied();
            Self::load(&mut self.graph, g0, before.as_ref(), rel)?;
            let mut next = [[0f32; MAX_STATE]; N];
            engine.predict_next(&self.graph, next.part_mut(..n))?;
            if let Some(s) = self.seg.get_mut(t - k * S) {
                *s = next;
            }
            if let Some(f) = observe.as_deref_mut() {
                f(t + 1, &next);
                if t + 1 == (k + 1) * S {
                    if let Some(m) = self.marks.get_mut(k + 1) {
                        *m = next;
                    }
                }
            }
        }
        Ok(())
    }

    /// The forward pass: every step from `g0`, the states shown to `obj` in order
    /// ([`Objective::begin`], [`Objective::observe`]), the checkpoints kept; the last
    /// segment stays in memory. Returns the number of segments.
    fn forward<const F: usize>(
        &mut self,
        engine: &mut Engine<'_, '_, N, R, F>,
        rel: &mut impl Relations<N, R>,
        g0: &Graph<N, R>,
        obj: &mut impl Objective<N>,
    ) -> Result<usize> {
        if S == 0 || C == 0 {
            return Err(Error::CallParameter {
                what: "checkpointed rollout: C and S must be positive",
            });
        }
        let h = self.horizon.min(Self::MAX_HORIZON);
        let segments = h.div_ceil(S);
        obj.begin();
        let mut see = |t: usize, s: &State<N>| obj.observe(t, s);
        for k in 0..segments {
            let to = ((k + 1) * S).min(h);
            self.run_segment(engine, rel, g0, k, to, Some(&mut see))?;
        }
        Ok(segments)
    }

    /// Makes segment `k` (of `segments`) the one held: the last is held after the forward
    /// pass; an earlier one is recomputed from its checkpoint, its last state read from the
    /// next checkpoint. Returns the segment's steps `from .. to`.
    fn hold_segment<const F: usize>(
        &mut self,
        engine: &mut Engine<'_, '_, N, R, F>,
        rel: &mut impl Relations<N, R>,
        g0: &Graph<N, R>,
        k: usize,
        segments: usize,
    ) -> Result<(usize, usize)> {
        let h = self.horizon.min(Self::MAX_HORIZON);
        let (from, to) = (k * S, ((k + 1) * S).min(h));
        if k + 1 < segments {
            self.run_segment(engine, rel, g0, k, to - 1, None)?;
            if let (Some(m), Some(s)) = (self.marks.get(k + 1), self.seg.get_mut(S - 1)) {
                *s = *m;
            }
        }
        Ok((from, to))
    }

    /// The cost of the rollout from `g0` (no gradient): the forward pass, then the stage
    /// costs from the last step to the first (segments before the last recomputed).
    pub fn cost<const F: usize>(
        &mut self,
        engine: &mut Engine<'_, '_, N, R, F>,
        rel: &mut impl Relations<N, R>,
        g0: &Graph<N, R>,
        obj: &mut impl Objective<N>,
    ) -> Result<f32> {
        let segments = self.forward(engine, rel, g0, obj)?;
        let mut scratch = [[0f32; MAX_STATE]; N];
        let mut c = 0.0;
        for k in (0..segments).rev() {
            let (from, to) = self.hold_segment(engine, rel, g0, k, segments)?;
            for t in (from..to).rev() {
                if let Some(state) = self.seg.get(t - from) {
                    c += obj.stage(t + 1, state, &mut scratch);
                }
            }
        }
        finite_cost(c)
    }

    /// The cost of the rollout from `g0` and its gradient with respect to the initial
    /// states and the attributes (back-propagation through time, one segment at a time,
    /// each step's activations recomputed from its state).
    pub fn cost_and_grad<const F: usize>(
        &mut self,
        engine: &mut Engine<'_, '_, N, R, F>,
        rel: &mut impl Relations<N, R>,
        g0: &Graph<N, R>,
        obj: &mut impl Objective<N>,
    ) -> Result<f32> {
        let segments = self.forward(engine, rel, g0, obj)?;
        let mut dstate = [[0f32; MAX_STATE]; N];
        self.dattr = [[0.0; MAX_ATTR]; N];
        let mut c = 0.0;
        for k in (0..segments).rev() {
            let (from, to) = self.hold_segment(engine, rel, g0, k, segments)?;
            for t in (from..to).rev() {
                if let Some(state) = self.seg.get(t - from) {
                    c += obj.stage(t + 1, state, &mut dstate);
                }
                let before = self.before(k, t).copied();
                Self::load(&mut self.graph, g0, before.as_ref(), rel)?;
                let (graph, grad) = (&self.graph, &mut self.grad);
                backprop_step(engine, graph, &mut dstate, grad, &mut self.dattr)?;
            }
        }
        self.dinit = dstate;
        finite_cost(c)
    }
}

//! Shooting over a horizon with Adam on the action sequence, box constraints, a fixed
//! iteration budget and a warm start by shifting the previous plan (receding-horizon MPC).

use super::adam::adam_update;
use super::objective::{Objective, Relations};
use crate::error::{Error, Result};
use crate::graph::{Graph, GraphDims, MAX_ACTION, MAX_ATTR, MAX_STATE};
use crate::model::{Engine, GraphGrad};
use crate::part::{copy, Part};

/// One step of back-propagation through time on `graph`, the step's loaded input graph:
/// `dstate`, the cost's gradient with respect to the state after the step, becomes its
/// gradient with respect to the state before it, and the step's attribute gradient is added
/// into `dattr`; `grad` holds the step's whole gradient afterwards.
pub(super) fn backprop_step<const N: usize, const R: usize, const F: usize>(
    engine: &mut Engine<'_, '_, N, R, F>,
    graph: &Graph<N, R>,
    dstate: &mut [[f32; MAX_STATE]; N],
    grad: &mut GraphGrad<N, R>,
    dattr: &mut [[f32; MAX_ATTR]; N],
) -> Result<()> {
    grad.clear();
    engine.step_vjp(graph, dstate.part(..graph.n_objects()), grad)?;
    *dstate = grad.state;
    for (a, g) in dattr.iter_mut().zip(&grad.attr) {
        for (x, y) in a.iter_mut().zip(g) {
            *x += *y;
        }
    }
    Ok(())
}

/// A rollout's summed cost, or the error of a non-finite one.
pub(super) fn finite_cost(c: f32) -> Result<f32> {
    if c.is_finite() {
        Ok(c)
    } else {
        Err(Error::OutputNotFinite { index: 0 })
    }
}

/// How to plan: iterations, step size, which objects' actions are controls, and bounds.
#[derive(Clone, Debug)]
pub struct PlanConfig<const N: usize> {
    /// Adam iterations per call (the fixed budget).
    pub iters: usize,
    /// Adam's learning rate, in action units.
    pub lr: f32,
    /// Objects whose actions are optimised; the others keep the plan's values.
    pub controlled: [bool; N],
    /// Lower bound of each action component.
    pub lo: [f32; MAX_ACTION],
    /// Upper bound of each action component.
    pub hi: [f32; MAX_ACTION],
    /// Evaluate the plan the last Adam step made and keep the best plan evaluated (`true`),
    /// or keep the last step's plan without evaluating it (`false`: one rollout fewer per
    /// call, what a tick budget of one iteration needs).
    pub evaluate_last: bool,
}

/// What one call of [`Planner::optimize`] did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlanReport {
    /// Cost of the plan it started from.
    pub initial_cost: f32,
    /// The lowest cost it evaluated: that of the plan it kept, unless
    /// [`PlanConfig::evaluate_last`] is off (then the kept plan is the last step's, not
    /// evaluated).
    pub best_cost: f32,
    /// Iterations run.
    pub iters: usize,
}

/// Memory of planning over `T` steps for graphs of `N` objects and `R` relations: the `T`
/// predicted states, the plan, its gradient, Adam's moments and the best plan, plus one
/// working graph and its gradient. Its size is fixed at compile time ([`Planner::BYTES`]);
/// activations live in the engine's workspace, which needs
/// [`crate::Model::grad_arena_floats`].
#[derive(Clone)]
pub struct Planner<const N: usize, const R: usize, const T: usize> {
    traj: [[[f32; MAX_STATE]; N]; T],
    plan: [[[f32; MAX_ACTION]; N]; T],
    best: [[[f32; MAX_ACTION]; N]; T],
    dplan: [[[f32; MAX_ACTION]; N]; T],
    m: [[[f32; MAX_ACTION]; N]; T],
    v: [[[f32; MAX_ACTION]; N]; T],
    graph: Graph<N, R>,
    grad: GraphGrad<N, R>,
    dinit: [[f32; MAX_STATE]; N],
    dattr: [[f32; MAX_ATTR]; N],
    /// Steps planned (`1..=T`): the rollouts, costs and gradients cover the first
    /// `horizon` steps of the plan.
    horizon: usize,
}

impl<const N: usize, const R: usize, const T: usize> Planner<N, R, T> {
    /// Size in bytes.
    pub const BYTES: usize = core::mem::size_of::<Self>();

    /// A zero plan for graphs of `dims` (usable in a `static`).
    pub const fn new(dims: GraphDims) -> Self {
        Self {
            traj: [[[0.0; MAX_STATE]; N]; T],
            plan: [[[0.0; MAX_ACTION]; N]; T],
            best: [[[0.0; MAX_ACTION]; N]; T],
            dplan: [[[0.0; MAX_ACTION]; N]; T],
            m: [[[0.0; MAX_ACTION]; N]; T],
            v: [[[0.0; MAX_ACTION]; N]; T],
            graph: Graph::empty(dims),
            grad: GraphGrad::new(),
            dinit: [[0.0; MAX_STATE]; N],
            dattr: [[0.0; MAX_ATTR]; N],
            horizon: T,
        }
    }

    /// The steps planned: `T` unless [`Planner::set_horizon`] shortened it.
    pub const fn horizon(&self) -> usize {
        self.horizon
    }

    /// Plans over the first `steps` steps of the plan (clamped to `1..=T`; a plan to an
    /// episode's end shortens it as the end nears): rollouts, costs and gradients stop
    /// there, the plan's later steps get a zero gradient and keep their values, and
    /// [`Planner::trajectory`] holds `steps` predicted states. Returns the horizon set.
    pub fn set_horizon(&mut self, steps: usize) -> usize {
        self.horizon = steps.clamp(1, T.max(1));
        self.horizon
    }

    /// The plan: `plan[t][i]` is object `i`'s action at step `t`.
    pub fn plan(&self) -> &[[[f32; MAX_ACTION]; N]; T] {
        &self.plan
    }

    /// The plan, to set a first guess.
    pub fn plan_mut(&mut self) -> &mut [[[f32; MAX_ACTION]; N]; T] {
        &mut self.plan
    }

    /// The action to apply now (the plan's first step).
    pub fn first_action(&self) -> &[[f32; MAX_ACTION]; N] {
        &self.plan[0]
    }

    /// The states predicted by the last rollout: `trajectory()[t - 1]` after step `t`.
    pub fn trajectory(&self) -> &[[[f32; MAX_STATE]; N]; T] {
        &self.traj
    }

    /// Gradient of the last [`Planner::cost_and_grad`] with respect to the initial states.
    pub fn initial_state_grad(&self) -> &[[f32; MAX_STATE]; N] {
        &self.dinit
    }

    /// Gradient of the last [`Planner::cost_and_grad`] with respect to the object
    /// attributes (summed over the steps).
    pub fn attr_grad(&self) -> &[[f32; MAX_ATTR]; N] {
        &self.dattr
    }

    /// Gradient of the last [`Planner::cost_and_grad`] with respect to the plan.
    pub fn plan_grad(&self) -> &[[[f32; MAX_ACTION]; N]; T] {
        &self.dplan
    }

    /// Warm start for the next control period: the plan moves one step earlier and the last
    /// step repeats its action.
    pub fn shift(&mut self) {
        if T > 1 {
            self.plan.copy_within(1.., 0);
        }
    }

    /// Loads step `t`'s input graph into the working graph: `g0`'s objects and relations with
    /// the state before step `t` and the plan's actions, relations updated.
    fn load_step(
        &mut self,
        g0: &Graph<N, R>,
        t: usize,
        rel: &mut impl Relations<N, R>,
    ) -> Result<()> {
        self.graph.clone_from(g0);
        if let Some(prev) = t.checked_sub(1).and_then(|p| self.traj.get(p)) {
            copy(self.graph.state_rows_mut(), prev);
        }
        if let Some(plan) = self.plan.get(t) {
            copy(self.graph.action_rows_mut(), plan);
        }
        rel.update(&mut self.graph)
    }

    /// Rolls the model out over the horizon from `g0` with the current plan, keeping the
    /// predicted states.
    pub fn rollout<const F: usize>(
        &mut self,
        engine: &mut Engine<'_, '_, N, R, F>,
        rel: &mut impl Relations<N, R>,
        g0: &Graph<N, R>,
    ) -> Result<()> {
        let n = g0.n_objects();
        for t in 0..self.horizon.min(T) {
            self.load_step(g0, t, rel)?;
            let mut next = [[0f32; MAX_STATE]; N];
            engine.predict_next(&self.graph, next.part_mut(..n))?;
            if let Some(s) = self.traj.get_mut(t) {
                *s = next;
            }
        }
        Ok(())
    }

    /// The cost of the current plan from `g0` (a rollout, no gradient).
    pub fn cost<const F: usize>(
        &mut self,
        engine: &mut Engine<'_, '_, N, R, F>,
        rel: &mut impl Relations<N, R>,
        g0: &Graph<N, R>,
        obj: &mut impl Objective<N>,
    ) -> Result<f32> {
        self.rollout(engine, rel, g0)?;
        let h = self.horizon.min(T);
        obj.prepare(self.traj.part(..h));
        let mut scratch = [[0f32; MAX_STATE]; N];
        let mut c = 0.0;
        for (t, state) in self.traj.part(..h).iter().enumerate().rev() {
            c += obj.stage(t + 1, state, &mut scratch);
        }
        finite_cost(c)
    }

    /// The cost of the current plan from `g0` and its gradient with respect to the plan,
    /// the initial states and the attributes (back-propagation through time: each step's
    /// activations are recomputed from its stored state).
    pub fn cost_and_grad<const F: usize>(
        &mut self,
        engine: &mut Engine<'_, '_, N, R, F>,
        rel: &mut impl Relations<N, R>,
        g0: &Graph<N, R>,
        obj: &mut impl Objective<N>,
    ) -> Result<f32> {
        self.rollout(engine, rel, g0)?;
        let h = self.horizon.min(T);
        obj.prepare(self.traj.part(..h));
        let mut dstate = [[0f32; MAX_STATE]; N];
        self.dattr = [[0.0; MAX_ATTR]; N];
        for d in self.dplan.part_mut(h..) {
            *d = [[0.0; MAX_ACTION]; N];
        }
        let mut c = 0.0;
        for t in (0..h).rev() {
            if let Some(state) = self.traj.get(t) {
                c += obj.stage(t + 1, state, &mut dstate);
            }
            self.load_step(g0, t, rel)?;
            let (graph, grad) = (&self.graph, &mut self.grad);
            backprop_step(engine, graph, &mut dstate, grad, &mut self.dattr)?;
            if let Some(d) = self.dplan.part_mut(t..t + 1).first_mut() {
                *d = self.grad.action;
            }
        }
        self.dinit = dstate;
        finite_cost(c)
    }

    /// Shooting: `cfg.iters` Adam steps on the controlled actions from the current plan
    /// (fresh moments), each clamped to the bounds; keeps the best plan evaluated. The
    /// number of model evaluations is fixed: `iters` rollouts with their backward passes,
    /// and one final rollout.
    pub fn optimize<const F: usize>(
        &mut self,
        engine: &mut Engine<'_, '_, N, R, F>,
        rel: &mut impl Relations<N, R>,
        g0: &Graph<N, R>,
        obj: &mut impl Objective<N>,
        cfg: &PlanConfig<N>,
    ) -> Result<PlanReport> {
        self.clamp(cfg);
        self.m = [[[0.0; MAX_ACTION]; N]; T];
        self.v = [[[0.0; MAX_ACTION]; N]; T];
        shoot(
            self,
            cfg.iters,
            cfg.evaluate_last,
            |p, grad| {
                if grad {
                    p.cost_and_grad(engine, rel, g0, obj)
                } else {
                    p.cost(engine, rel, g0, obj)
                }
            },
            |p, it| {
                for step in p.dplan.iter_mut() {
                    for (row, on) in step.iter_mut().zip(&cfg.controlled) {
                        if !*on {
                            *row = [0.0; MAX_ACTION];
                        }
                    }
                }
                adam_update(
                    p.plan.as_flattened_mut().as_flattened_mut(),
                    p.dplan.as_flattened().as_flattened(),
                    p.m.as_flattened_mut().as_flattened_mut(),
                    p.v.as_flattened_mut().as_flattened_mut(),
                    it as f32,
                    cfg.lr,
                );
                p.clamp(cfg);
            },
            |p| p.best = p.plan,
            |p| p.plan = p.best,
        )
    }

    fn clamp(&mut self, cfg: &PlanConfig<N>) {
        for step in self.plan.iter_mut() {
            for (row, on) in step.iter_mut().zip(&cfg.controlled) {
                if *on {
                    // max then min: NaN bounds or lo > hi never panic (f32::clamp would).
                    for (k, a) in row.iter_mut().enumerate() {
                        *a = a.max(cfg.lo[k]).min(cfg.hi[k]);
                    }
                }
            }
        }
    }
}

/// The shooting loop shared by the planners: `iters` evaluations with gradient, each
/// followed by a descent step (`descend(p, t)`, Adam's step count `t` from 1), then, with
/// `evaluate_last`, one evaluation without. The best plan evaluated is kept (`keep` after a
/// gradient evaluation that improved on every earlier one); when the final plan is no
/// better, `restore` goes back to it. Without `evaluate_last` the last descent's plan stays,
/// unevaluated (with `iters == 0`, the plan is evaluated once all the same). The number of
/// model evaluations is fixed by `iters` and `evaluate_last`.
pub(crate) fn shoot<P>(
    p: &mut P,
    iters: usize,
    evaluate_last: bool,
    mut evaluate: impl FnMut(&mut P, bool) -> Result<f32>,
    mut descend: impl FnMut(&mut P, usize),
    mut keep: impl FnMut(&mut P),
    mut restore: impl FnMut(&mut P),
) -> Result<PlanReport> {
    let mut initial = f32::NAN;
    let mut best = f32::INFINITY;
    for it in 0..iters {
        let c = evaluate(p, true)?;
        if it == 0 {
            initial = c;
        }
        if c < best {
            best = c;
            keep(p);
        }
        descend(p, it + 1);
    }
    if !evaluate_last && iters > 0 {
        return Ok(PlanReport {
            initial_cost: initial,
            best_cost: best,
            iters,
        });
    }
    let c = evaluate(p, false)?;
    if iters == 0 {
        initial = c;
    }
    if c < best {
        best = c;
    } else {
        restore(p);
    }
    Ok(PlanReport {
        initial_cost: initial,
        best_cost: best,
        iters,
    })
}

//! What a plan minimises, and how relations follow the predicted states.

use crate::error::Result;
use crate::graph::{Graph, MAX_STATE};

/// A cost on a predicted trajectory: `sum over t of stage(t, state_t)`, `t = 1..=T` (the
/// states after each step).
pub trait Objective<const N: usize> {
    /// Called once per rollout with every predicted state (`traj[t - 1]` is the state after
    /// step `t`), before the stage costs: a cost on the whole trajectory (a maximum, say)
    /// can find what it needs here.
    fn prepare(&mut self, _traj: &[[[f32; MAX_STATE]; N]]) {}

    /// The cost of the state after step `t` (`1..=T`), whose gradient with respect to that
    /// state is *added* into `grad`.
    fn stage(
        &self,
        t: usize,
        state: &[[f32; MAX_STATE]; N],
        grad: &mut [[f32; MAX_STATE]; N],
    ) -> f32;
}

/// Rebuilds a graph's relations from its states before each predicted step (contacts that
/// come and go); the gradient treats them as fixed within a step.
pub trait Relations<const N: usize, const R: usize> {
    /// Updates `g`'s relations for its current states.
    fn update(&mut self, g: &mut Graph<N, R>) -> Result<()>;
}

/// Relations that never change (a Newton's cradle, springs).
impl<const N: usize, const R: usize> Relations<N, R> for () {
    fn update(&mut self, _g: &mut Graph<N, R>) -> Result<()> {
        Ok(())
    }
}

/// L2 to a goal configuration: `weight_t * sum over the chosen objects of |p - goal|^2` on
/// the positions, with weight 1 at the final step and `running` at earlier steps.
#[derive(Clone, Debug)]
pub struct GoalL2<const N: usize> {
    /// Goal positions `[x, y]` per object.
    pub goal: [[f32; 2]; N],
    /// Which objects count.
    pub mask: [bool; N],
    /// Horizon `T`: the final step has weight 1.
    pub horizon: usize,
    /// Weight of the steps before the last.
    pub running: f32,
}

impl<const N: usize> Objective<N> for GoalL2<N> {
    fn stage(
        &self,
        t: usize,
        state: &[[f32; MAX_STATE]; N],
        grad: &mut [[f32; MAX_STATE]; N],
    ) -> f32 {
        let w = if t == self.horizon { 1.0 } else { self.running };
        if w == 0.0 {
            return 0.0;
        }
        let mut c = 0.0;
        for ((s, g), (goal, on)) in state
            .iter()
            .zip(grad.iter_mut())
            .zip(self.goal.iter().zip(&self.mask))
        {
            if *on {
                for k in 0..2 {
                    let d = s[k] - goal[k];
                    c += w * d * d;
                    g[k] += 2.0 * w * d;
                }
            }
        }
        c
    }
}

/// L2 to a target height: `(max over t of state[object][coord] - target)^2`, e.g. the right
/// ball of a cradle reaching a height. The gradient flows to the step of the maximum.
#[derive(Clone, Debug)]
pub struct TargetHeight {
    /// The object whose height counts.
    pub object: usize,
    /// Its height coordinate (1 for `y`).
    pub coord: usize,
    /// The target height.
    pub target: f32,
    argmax: usize,
    max: f32,
}

impl TargetHeight {
    /// A target height for `object`'s coordinate `coord`.
    pub const fn new(object: usize, coord: usize, target: f32) -> Self {
        Self {
            object,
            coord,
            target,
            argmax: 0,
            max: f32::NEG_INFINITY,
        }
    }

    /// The highest predicted value of the last rollout.
    pub fn max(&self) -> f32 {
        self.max
    }
}

impl<const N: usize> Objective<N> for TargetHeight {
    fn prepare(&mut self, traj: &[[[f32; MAX_STATE]; N]]) {
        self.max = f32::NEG_INFINITY;
        self.argmax = 0;
        for (t, s) in traj.iter().enumerate() {
            if let Some(v) = s.get(self.object).and_then(|o| o.get(self.coord)) {
                if *v > self.max {
                    self.max = *v;
                    self.argmax = t + 1;
                }
            }
        }
    }

    fn stage(
        &self,
        t: usize,
        _state: &[[f32; MAX_STATE]; N],
        grad: &mut [[f32; MAX_STATE]; N],
    ) -> f32 {
        if t != self.argmax {
            return 0.0;
        }
        let d = self.max - self.target;
        if let Some(g) = grad
            .get_mut(self.object)
            .and_then(|o| o.get_mut(self.coord))
        {
            *g += 2.0 * d;
        }
        d * d
    }
}

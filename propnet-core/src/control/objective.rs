//! What a plan minimises, and how relations follow the predicted states.

use crate::error::Result;
use crate::graph::{Graph, MAX_STATE};

/// A cost on a predicted trajectory: `sum over t of stage(t, state_t)`, `t = 1..=T` (the
/// states after each step).
pub trait Objective<const N: usize> {
    /// Called once per rollout with every predicted state (`traj[t - 1]` is the state after
    /// step `t`), before the stage costs: a cost on the whole trajectory (a maximum, say)
    /// can find what it needs here. By default [`Objective::begin`], then
    /// [`Objective::observe`] for each state in order.
    fn prepare(&mut self, traj: &[[[f32; MAX_STATE]; N]]) {
        self.begin();
        for (t, s) in traj.iter().enumerate() {
            self.observe(t + 1, s);
        }
    }

    /// The streaming form of [`Objective::prepare`], for rollouts that do not keep every
    /// state: a new rollout starts.
    fn begin(&mut self) {}

    /// The streaming form of [`Objective::prepare`]: the state after step `t`, `t = 1, 2, ...`
    /// in order.
    fn observe(&mut self, _t: usize, _state: &[[f32; MAX_STATE]; N]) {}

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

/// L2 to a target height: `(max over t of h_t - target)^2`, e.g. the right ball of a cradle
/// reaching a height. The gradient flows to the step of the maximum.
///
/// The height read at step `t` is the state's coordinate `coord` (`y`), or with
/// [`TargetHeight::apex`] the apex height `y + (vx^2 + vy^2) / (2 g)`: where a body of that
/// energy swinging or flying freely under gravity `g` comes to rest (the `[x, y, vx, vy]`
/// layout: velocities at coordinates 2 and 3). The apex is reached as soon as the body has
/// its energy, so the rollout can stop there ([`TargetHeight::until`]) instead of following
/// the body up.
#[derive(Clone, Debug)]
pub struct TargetHeight {
    /// The object whose height counts.
    pub object: usize,
    /// Its height coordinate (1 for `y`).
    pub coord: usize,
    /// The target height.
    pub target: f32,
    /// Gravity of the apex reading; 0: the plain height.
    pub gravity: f32,
    /// Only the states after steps `1..=until` count.
    pub until: usize,
    argmax: usize,
    max: f32,
}

impl TargetHeight {
    /// A target height for `object`'s coordinate `coord`, over the whole rollout.
    pub const fn new(object: usize, coord: usize, target: f32) -> Self {
        Self {
            object,
            coord,
            target,
            gravity: 0.0,
            until: usize::MAX,
            argmax: 0,
            max: f32::NEG_INFINITY,
        }
    }

    /// Reads the apex height under gravity `g` (> 0) instead of the height.
    pub const fn apex(mut self, g: f32) -> Self {
        self.gravity = g;
        self
    }

    /// Counts only the states after the first `until` steps.
    pub const fn until(mut self, until: usize) -> Self {
        self.until = until;
        self
    }

    /// The highest predicted value of the last rollout.
    pub fn max(&self) -> f32 {
        self.max
    }

    /// The step (1-based) of the highest predicted value of the last rollout (0: none).
    pub fn argmax(&self) -> usize {
        self.argmax
    }

    /// The height read from one object's state, and its velocity coordinates' weight
    /// `1 / g` in it (0 for the plain height).
    fn read(&self, s: &[f32; MAX_STATE]) -> Option<(f32, f32)> {
        let y = *s.get(self.coord)?;
        if self.gravity > 0.0 {
            let inv = 1.0 / self.gravity;
            let (vx, vy) = (*s.get(2)?, *s.get(3)?);
            Some((y + 0.5 * (vx * vx + vy * vy) * inv, inv))
        } else {
            Some((y, 0.0))
        }
    }
}

impl<const N: usize> Objective<N> for TargetHeight {
    fn begin(&mut self) {
        self.max = f32::NEG_INFINITY;
        self.argmax = 0;
    }

    fn observe(&mut self, t: usize, s: &[[f32; MAX_STATE]; N]) {
        if t > self.until {
            return;
        }
        if let Some((v, _)) = s.get(self.object).and_then(|o| self.read(o)) {
            if v > self.max {
                self.max = v;
                self.argmax = t;
            }
        }
    }

    fn stage(
        &self,
        t: usize,
        state: &[[f32; MAX_STATE]; N],
        grad: &mut [[f32; MAX_STATE]; N],
    ) -> f32 {
        if t != self.argmax {
            return 0.0;
        }
        let d = self.max - self.target;
        let (Some(s), Some(g)) = (state.get(self.object), grad.get_mut(self.object)) else {
            return d * d;
        };
        let inv = self.read(s).map_or(0.0, |r| r.1);
        if let Some(gy) = g.get_mut(self.coord) {
            *gy += 2.0 * d;
        }
        if inv > 0.0 {
            for (gk, v) in g.iter_mut().zip(s).skip(2).take(2) {
                *gk += 2.0 * d * v * inv;
            }
        }
        d * d
    }
}

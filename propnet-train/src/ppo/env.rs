//! What the model-free policy sees and does on each task, and the ground-truth scenes as
//! environments for its training.
//!
//! The observation and action maps are the ones the evaluated controllers
//! ([`DrlRope`], [`DrlBox`]) use, so a policy acts in training as it is measured.

use super::policy::Policy;
use propnet_core::graph::MAX_STATE;
use propnet_core::Error;
use propnet_tasks::boxes::{self, chamfer, visible_states, BoxController, BoxScene, Protocol};
use propnet_tasks::rope::{self, goal_mse, sense, Rope, RopeController, IMPULSE_MAX, MAX_MASSES};
use serde::{Deserialize, Serialize};

/// A task a policy is trained for.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Task {
    /// The rope at 15 masses, our episodes ([`rope::EPISODE`] steps).
    Rope,
    /// The rope at 15 masses, the authors' episodes ([`rope::AUTHORS_EPISODE`] steps).
    RopeAuthors,
    /// Box pushing, our episodes ([`Protocol::Ours`]).
    BoxOurs,
    /// Box pushing, the authors' episodes ([`Protocol::Authors`]).
    BoxAuthors,
}

impl core::fmt::Display for Task {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(match self {
            Task::Rope => "rope",
            Task::RopeAuthors => "rope (the authors' protocol)",
            Task::BoxOurs => "box (our protocol)",
            Task::BoxAuthors => "box (the authors' protocol)",
        })
    }
}

/// Rope observation per mass slot: `[x, y, vx, vy, goal x - x, goal y - y, present]`.
const ROPE_SLOT: usize = 7;
/// Box observation per visible-box slot: `[x, y, cos 4θ, sin 4θ, vx, vy, present]`.
const BOX_SLOT: usize = 7;
/// Box observation per goal-box slot: `[x, y, present]`.
const GOAL_SLOT: usize = 3;
/// Rope reward scale: the reward of a step is the fall of the goal MSE over this.
pub const ROPE_REWARD_SCALE: f64 = 100.0;
/// Box reward scale: the reward of a step is the fall of the Chamfer distance over this.
pub const BOX_REWARD_SCALE: f64 = 10.0;
/// The pusher velocity of action 0, and its change per unit action.
const BOX_ACTION: [f32; 2] = [-250.0, 350.0];

impl Task {
    /// Observation length.
    pub const fn obs_dim(self) -> usize {
        match self {
            // Masses from the free end, the two cylinders `[x, y, radius]`, the time.
            Task::Rope | Task::RopeAuthors => MAX_MASSES * ROPE_SLOT + 6 + 1,
            // Visible boxes and goal boxes by x, then the pusher's x and velocity, the time.
            Task::BoxOurs | Task::BoxAuthors => boxes::N * (BOX_SLOT + GOAL_SLOT) + 3,
        }
    }

    /// Action length: the two free-end impulses, or the pusher's velocity.
    pub const fn act_dim(self) -> usize {
        match self {
            Task::Rope | Task::RopeAuthors => 4,
            Task::BoxOurs | Task::BoxAuthors => 1,
        }
    }

    /// The box protocol of a box task.
    pub fn protocol(self) -> Option<Protocol> {
        match self {
            Task::Rope | Task::RopeAuthors => None,
            Task::BoxOurs => Some(Protocol::Ours),
            Task::BoxAuthors => Some(Protocol::Authors),
        }
    }

    /// A fresh environment of this task.
    pub fn env(self) -> Box<dyn Env> {
        match (self, self.protocol()) {
            (Task::RopeAuthors, _) => Box::new(RopeEnv::new(rope::Protocol::Authors)),
            (_, None) => Box::new(RopeEnv::new(rope::Protocol::Ours)),
            (_, Some(p)) => Box::new(BoxEnv::new(p)),
        }
    }
}

/// The rope observation of sensed rows `states` (masses, then the two cylinders) at step
/// `t` of an episode of `steps`, for goal positions `goal` and cylinder radii `cyl_radius`
/// (as the controller is told them: the Bias condition scales them).
pub fn rope_obs(
    t: usize,
    steps: usize,
    states: &[[f32; MAX_STATE]],
    goal: &[[f32; 2]],
    cyl_radius: [f32; 2],
) -> Vec<f32> {
    let m = states.len().saturating_sub(2).min(MAX_MASSES);
    let mut o = vec![0f32; Task::Rope.obs_dim()];
    for (k, slot) in o.chunks_exact_mut(ROPE_SLOT).take(m).enumerate() {
        let i = m - 1 - k;
        let s = states[i];
        let g = goal.get(i).copied().unwrap_or([s[0], s[1]]);
        slot.copy_from_slice(&[s[0], s[1], s[2], s[3], g[0] - s[0], g[1] - s[1], 1.0]);
    }
    let tail = &mut o[MAX_MASSES * ROPE_SLOT..];
    for (c, r) in (0..2).zip(cyl_radius) {
        let s = states.get(m + c).copied().unwrap_or([0.0; MAX_STATE]);
        tail[3 * c..3 * c + 3].copy_from_slice(&[s[0], s[1], r]);
    }
    tail[6] = t as f32 / steps.max(1) as f32;
    o
}

/// The impulses of a rope action (each component `a` in [-1, 1] of the impulse limit).
pub fn rope_action(a: &[f32]) -> [[f32; 2]; 2] {
    let u = |k: usize| a.get(k).map_or(0.0, |v| v.clamp(-1.0, 1.0) * IMPULSE_MAX);
    [[u(0), u(1)], [u(2), u(3)]]
}

/// The box observation at step `t` of an episode of `steps`: every box's state, which are
/// visible, the last action `[pusher x, velocity]`, the goal's visible boxes.
pub fn box_obs(
    t: usize,
    steps: usize,
    states: &[[f32; 6]],
    vis: &[bool],
    action: [f32; 2],
    goal: &[[f32; 6]],
) -> Vec<f32> {
    let by_x = |mut v: Vec<[f32; 6]>| {
        v.sort_by(|a, b| a[0].total_cmp(&b[0]));
        v
    };
    let seen = by_x(visible_states(states, vis));
    let goal = by_x(goal.to_vec());
    let mut o = vec![0f32; Task::BoxOurs.obs_dim()];
    let (bs, rest) = o.split_at_mut(boxes::N * BOX_SLOT);
    for (slot, b) in bs.chunks_exact_mut(BOX_SLOT).zip(&seen) {
        let a = 4.0 * b[2];
        slot.copy_from_slice(&[b[0], b[1], a.cos(), a.sin(), b[3], b[4], 1.0]);
    }
    let (gs, tail) = rest.split_at_mut(boxes::N * GOAL_SLOT);
    for (slot, b) in gs.chunks_exact_mut(GOAL_SLOT).zip(&goal) {
        slot.copy_from_slice(&[b[0], b[1], 1.0]);
    }
    tail.copy_from_slice(&[action[0], action[1], t as f32 / steps.max(1) as f32]);
    o
}

/// The pusher velocity of a box action.
pub fn box_action(a: &[f32]) -> f32 {
    let p = boxes::BoxParams::default();
    let v = BOX_ACTION[0] + BOX_ACTION[1] * a.first().copied().unwrap_or(0.0);
    v.max(p.xdot[0]).min(p.xdot[1])
}

/// A task's episodes as an environment: `reset` starts episode `index` of `seed`, `step`
/// applies an action and gives the next observation, the reward and whether the episode
/// ended; `metric` is the task's metric at the current state (final goal MSE, Chamfer).
pub trait Env {
    /// Starts an episode; the first observation.
    fn reset(&mut self, seed: u64, index: u64) -> Vec<f32>;
    /// One step: the next observation, the reward, the end of the episode.
    fn step(&mut self, a: &[f32]) -> (Vec<f32>, f32, bool);
    /// The task's metric now (lower is better).
    fn metric(&self) -> f64;
}

/// The rope at 15 masses against the ground truth, as `rope::run_episode` runs it.
pub struct RopeEnv {
    protocol: rope::Protocol,
    rope: Option<(Rope, Vec<[f64; 2]>)>,
    goal: Vec<[f64; 2]>,
    goal32: Vec<[f32; 2]>,
    cyl_radius: [f32; 2],
    t: usize,
    mse: f64,
}

impl RopeEnv {
    /// An environment of `protocol`'s episodes.
    pub fn new(protocol: rope::Protocol) -> Self {
        Self {
            protocol,
            rope: None,
            goal: Vec::new(),
            goal32: Vec::new(),
            cyl_radius: [0.0; 2],
            t: 0,
            mse: f64::INFINITY,
        }
    }

    fn obs(&self) -> Vec<f32> {
        let steps = self.protocol.steps();
        match &self.rope {
            Some((r, v)) => rope_obs(self.t, steps, &sense(r, v), &self.goal32, self.cyl_radius),
            None => vec![0.0; Task::Rope.obs_dim()],
        }
    }
}

impl Env for RopeEnv {
    fn reset(&mut self, seed: u64, index: u64) -> Vec<f32> {
        let ep = rope::episode_of(self.protocol, 15, seed, index);
        self.goal32 = ep.goal.iter().map(|g| [g[0] as f32, g[1] as f32]).collect();
        self.cyl_radius = ep.init.cyl_radius.map(|r| r as f32);
        self.mse = goal_mse(&ep.init.pos, &ep.goal);
        self.goal = ep.goal;
        self.rope = Some((ep.init, ep.init_vel));
        self.t = 0;
        self.obs()
    }

    fn step(&mut self, a: &[f32]) -> (Vec<f32>, f32, bool) {
        let Some((rope, vel)) = self.rope.as_mut() else {
            return (self.obs(), 0.0, true);
        };
        let m = rope.pos.len();
        let mut imp = vec![[0.0f64; 2]; m];
        for (j, u) in rope_action(a).iter().enumerate() {
            imp[m - 2 + j] = u.map(|c| c as f64);
        }
        *vel = rope.step(&imp);
        let mse = goal_mse(&rope.pos, &self.goal);
        let r = ((self.mse - mse) / ROPE_REWARD_SCALE) as f32;
        self.mse = mse;
        self.t += 1;
        (self.obs(), r, self.t >= self.protocol.steps())
    }

    fn metric(&self) -> f64 {
        self.mse
    }
}

/// Box pushing against the ground truth, as `boxes::run_episode` runs it: the first step
/// still, then `steps - 1` pushes.
pub struct BoxEnv {
    protocol: Protocol,
    scene: Option<BoxScene>,
    states: Vec<[f32; 6]>,
    action: [f32; 2],
    goal: Vec<[f32; 6]>,
    t: usize,
    chamfer: f64,
}

impl BoxEnv {
    /// An environment of `protocol`'s episodes.
    pub fn new(protocol: Protocol) -> Self {
        Self {
            protocol,
            scene: None,
            states: Vec::new(),
            action: [0.0; 2],
            goal: Vec::new(),
            t: 0,
            chamfer: f64::INFINITY,
        }
    }

    fn visible(&self) -> Vec<bool> {
        self.scene
            .as_ref()
            .map_or_else(Vec::new, |s| s.visible(&self.states))
    }

    fn obs(&self) -> Vec<f32> {
        let steps = self.protocol.steps();
        let vis = self.visible();
        box_obs(self.t, steps, &self.states, &vis, self.action, &self.goal)
    }

    fn measure(&self) -> f64 {
        chamfer(&visible_states(&self.states, &self.visible()), &self.goal)
    }
}

impl Env for BoxEnv {
    fn reset(&mut self, seed: u64, index: u64) -> Vec<f32> {
        let ep = boxes::episode_of(self.protocol, seed, index);
        let (mut s, _) = boxes::pile(seed, index);
        self.states = s.step(0.0);
        self.action = [s.pusher_x, 0.0];
        self.scene = Some(s);
        self.goal = ep.goal_visible();
        self.t = 0;
        self.chamfer = self.measure();
        self.obs()
    }

    fn step(&mut self, a: &[f32]) -> (Vec<f32>, f32, bool) {
        let Some(s) = self.scene.as_mut() else {
            return (self.obs(), 0.0, true);
        };
        let xdot = box_action(a);
        self.states = s.step(xdot);
        self.action = [s.pusher_x, xdot];
        self.t += 1;
        let c = self.measure();
        // An empty view (infinite Chamfer) gives no reward rather than a non-finite one.
        let r = if c.is_finite() && self.chamfer.is_finite() {
            ((self.chamfer - c) / BOX_REWARD_SCALE) as f32
        } else {
            0.0
        };
        self.chamfer = c;
        (self.obs(), r, self.t + 1 >= self.protocol.steps())
    }

    fn metric(&self) -> f64 {
        self.chamfer
    }
}

/// The rope controller of a policy: its mean action on the rope observation.
pub struct DrlRope<'a> {
    /// The policy.
    pub policy: &'a Policy,
    /// Goal position of every mass.
    pub goal: Vec<[f32; 2]>,
    /// Cylinder radii as the controller is told them.
    pub cyl_radius: [f32; 2],
    /// Steps of the episode.
    pub steps: usize,
}

impl RopeController for DrlRope<'_> {
    fn act(&mut self, t: usize, states: &[[f32; MAX_STATE]]) -> Result<[[f32; 2]; 2], Error> {
        if states.len() < 4 {
            return Err(Error::GraphNoSuchObject {
                index: 3,
                count: states.len(),
            });
        }
        let o = rope_obs(t, self.steps, states, &self.goal, self.cyl_radius);
        Ok(rope_action(&self.policy.mean_value(&o).0))
    }
}

/// The box controller of a policy: its mean action on the box observation.
pub struct DrlBox<'a> {
    /// The policy.
    pub policy: &'a Policy,
    /// The goal's visible boxes.
    pub goal: Vec<[f32; 6]>,
    /// Steps of the episode.
    pub steps: usize,
}

impl BoxController for DrlBox<'_> {
    fn act(
        &mut self,
        t: usize,
        states: &[[f32; 6]],
        vis: &[bool],
        action: [f32; 2],
    ) -> Result<f32, Error> {
        let o = box_obs(t, self.steps, states, vis, action, &self.goal);
        Ok(box_action(&self.policy.mean_value(&o).0))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Acting through an environment with a policy's mean action gives the metric that the
    /// task's own episode loop gives with the policy's controller: the environment is the
    /// evaluated episode.
    #[test]
    fn an_environment_runs_the_evaluated_episode() {
        for task in [Task::Rope, Task::RopeAuthors, Task::BoxOurs] {
            let mut p = Policy::new(task, 2);
            p.actor = super::super::policy::Mlp::init(
                &p.actor.sizes,
                3.0,
                &mut propnet_tasks::Rng::new(5),
            );
            let mut env = task.env();
            let mut o = env.reset(77, 1);
            let mut ret = 0.0;
            let first = env.metric();
            loop {
                let (next, r, done) = env.step(&p.mean_value(&o).0);
                ret += r as f64;
                o = next;
                if done {
                    break;
                }
            }
            let want = match task {
                Task::Rope | Task::RopeAuthors => {
                    let protocol = match task {
                        Task::Rope => rope::Protocol::Ours,
                        _ => rope::Protocol::Authors,
                    };
                    let ep = rope::episode_of(protocol, 15, 77, 1);
                    let mut c = DrlRope {
                        policy: &p,
                        goal: ep.goal.iter().map(|g| [g[0] as f32, g[1] as f32]).collect(),
                        cyl_radius: ep.init.cyl_radius.map(|r| r as f32),
                        steps: ep.steps,
                    };
                    rope::run_episode(&ep, &mut c, None).unwrap()
                }
                _ => {
                    let ep = boxes::episode(77, 1);
                    let mut c = DrlBox {
                        policy: &p,
                        goal: ep.goal_visible(),
                        steps: ep.steps,
                    };
                    boxes::run_episode(&ep, &mut c).unwrap().chamfer
                }
            };
            assert_eq!(env.metric(), want, "{task}");
            // The rewards telescope to the metric's fall.
            let scale = match task {
                Task::Rope | Task::RopeAuthors => ROPE_REWARD_SCALE,
                _ => BOX_REWARD_SCALE,
            };
            assert!(
                (ret - (first - want) / scale).abs() < 1e-3,
                "{task}: {ret} vs {}",
                (first - want) / scale
            );
        }
    }

    /// Observations have the task's length whatever the rope's length or the view.
    #[test]
    fn observations_have_the_tasks_length() {
        for m in [10, 15, 20] {
            let ep = rope::episode(m, 3, 0);
            let rows = sense(&ep.init, &ep.init_vel);
            let goal: Vec<[f32; 2]> = ep.goal.iter().map(|g| [g[0] as f32, g[1] as f32]).collect();
            let o = rope_obs(0, ep.steps, &rows, &goal, [40.0, 50.0]);
            assert_eq!(o.len(), Task::Rope.obs_dim());
            // The free end comes first.
            assert_eq!(o[0], rows[m - 1][0]);
        }
        let o = box_obs(
            3,
            40,
            &[[1.0; 6]; 3],
            &[true, false, true],
            [500.0, 0.0],
            &[],
        );
        assert_eq!(o.len(), Task::BoxOurs.obs_dim());
        assert_eq!(
            rope_action(&[2.0, -2.0, 0.5, 0.0])[0],
            [IMPULSE_MAX, -IMPULSE_MAX]
        );
        assert_eq!(box_action(&[-10.0]), -600.0);
    }
}

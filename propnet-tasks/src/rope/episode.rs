//! Rope episodes against the ground truth: the initial rope, the goal made by random
//! forces, what the controller senses, and the closed loop.

use super::{goal_mse, state_row, Protocol, Rope, RopeController, RopeGoal, RopeParams};
use super::{GOAL_STEPS, IMPULSE_MAX, N, WARMUP};
use crate::rng::Rng;
use propnet_core::graph::MAX_STATE;
use propnet_core::Error;
use std::vec;
use std::vec::Vec;

/// What the controller senses: each mass's position and last recorded velocity, then the
/// cylinders (at rest), as state rows.
pub fn sense(rope: &Rope, vel: &[[f64; 2]]) -> Vec<[f32; MAX_STATE]> {
    let masses = rope.pos.iter().zip(vel);
    let mut rows: Vec<_> = masses
        .map(|(q, v)| state_row(q[0], q[1], v[0], v[1]))
        .collect();
    rows.extend(
        rope.cylinders
            .iter()
            .map(|c| state_row(c[0], c[1], 0.0, 0.0)),
    );
    rows
}

/// One episode: the initial rope, its recorded velocities, and the goal positions of the
/// masses (where `GOAL_STEPS` steps of random forces, like the datasets', take it).
#[derive(Clone, Debug)]
pub struct Episode {
    /// The rope at the start.
    pub init: Rope,
    /// Its recorded velocities at the start.
    pub init_vel: Vec<[f64; 2]>,
    /// Goal position of every mass.
    pub goal: Vec<[f64; 2]>,
    /// Steps of the episode.
    pub steps: usize,
}

impl Episode {
    /// The MPC's task: the rope's size, the cylinders' radii and the goal, as f32.
    pub fn task(&self) -> RopeGoal {
        let mut goal = [[0f32; 2]; N];
        for (g, q) in goal.iter_mut().zip(&self.goal) {
            *g = [q[0] as f32, q[1] as f32];
        }
        RopeGoal {
            masses: self.init.pos.len(),
            cyl_radius: self.init.cyl_radius.map(|r| r as f32),
            goal,
        }
    }
}

/// Episode `index` of `seed` for a rope of `masses` masses, of [`Protocol::Ours`].
pub fn episode(masses: usize, seed: u64, index: u64) -> Episode {
    episode_of(Protocol::Ours, masses, seed, index)
}

/// Episode `index` of `seed` for a rope of `masses` masses under `protocol`: the same
/// initial rope for both protocols; the goal after [`GOAL_STEPS`] of the datasets' impulses
/// ([`Protocol::Ours`]) or after [`AUTHORS_EPISODE`](super::AUTHORS_EPISODE) steps of the
/// authors' ([`Protocol::Authors`]).
pub fn episode_of(protocol: Protocol, masses: usize, seed: u64, index: u64) -> Episode {
    let params = RopeParams {
        masses,
        ..RopeParams::default()
    };
    let mut rng = Rng::for_rollout(seed, index);
    let mut rope = Rope::random(params, &mut rng, WARMUP);
    let a = rope.random_impulses(&mut rng);
    let init_vel = rope.step(&a);
    let init = rope.clone();
    match protocol {
        Protocol::Ours => {
            for _ in 0..GOAL_STEPS {
                let a = rope.random_impulses(&mut rng);
                rope.step(&a);
            }
        }
        Protocol::Authors => {
            for _ in 0..protocol.steps() {
                let a = rope.authors_impulses(&mut rng);
                rope.step(&a);
            }
        }
    }
    Episode {
        init,
        init_vel,
        goal: rope.pos.clone(),
        steps: protocol.steps(),
    }
}

/// Runs an episode with `ctl` against the ground-truth rope; returns the final goal MSE.
/// With `frames`, the masses' positions after every step are appended to it.
pub fn run_episode(
    ep: &Episode,
    ctl: &mut dyn RopeController,
    mut frames: Option<&mut Vec<Vec<[f64; 2]>>>,
) -> Result<f64, Error> {
    let mut rope = ep.init.clone();
    let mut vel = ep.init_vel.clone();
    let m = rope.pos.len();
    for t in 0..ep.steps {
        let before = sense(&rope, &vel);
        let a = ctl.act(t, &before)?;
        let mut imp = vec![[0.0f64; 2]; m];
        for (j, ak) in a.iter().enumerate() {
            let u = ak.map(|v| v.clamp(-IMPULSE_MAX, IMPULSE_MAX) as f64);
            imp[m - 2 + j] = u;
        }
        vel = rope.step(&imp);
        if let Some(f) = frames.as_deref_mut() {
            f.push(rope.pos.clone());
        }
        let after = sense(&rope, &vel);
        ctl.observe(t, &before, a, &after)?;
    }
    Ok(goal_mse(&rope.pos, &ep.goal))
}

//! Box-pushing episodes against the ground truth: the pile, the goal made by pushing the
//! same pile at an episode-specific constant speed, and the closed loop.

use super::{chamfer, BoxController, BoxParams, BoxScene, AUTHORS_EPISODE, EPISODE};
use crate::rng::Rng;
use propnet_core::Error;
use std::vec::Vec;

/// One episode: the pile of rollout `index` of `seed`, and the goal.
#[derive(Clone, Debug)]
pub struct Episode {
    /// Seed of the pile.
    pub seed: u64,
    /// Index of the pile.
    pub index: u64,
    /// Every box's state after the goal pushes.
    pub goal_states: Vec<[f32; 6]>,
    /// Which boxes the camera sees in the goal.
    pub goal_vis: Vec<bool>,
    /// The goal's pusher velocity (the constant one of [`Protocol::Ours`]; the mean of the
    /// random ones of [`Protocol::Authors`]).
    pub goal_xdot: f32,
    /// Steps of the episode (states, the first one still).
    pub steps: usize,
}

/// How an episode's goal is made.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Protocol {
    /// [`EPISODE`] steps: the first still, then a constant pusher velocity from U(-400, -100).
    Ours,
    /// The authors' released MPC's: [`AUTHORS_EPISODE`] steps, the first still, then pusher
    /// velocities from the scene's range U(-600, 100), redrawn every step.
    Authors,
}

impl Protocol {
    /// Steps of its episodes.
    pub const fn steps(self) -> usize {
        match self {
            Protocol::Ours => EPISODE,
            Protocol::Authors => AUTHORS_EPISODE,
        }
    }
}

impl Episode {
    /// The goal's visible boxes' states.
    pub fn goal_visible(&self) -> Vec<[f32; 6]> {
        visible_states(&self.goal_states, &self.goal_vis)
    }
}

/// The pile of episode `index` of `seed` (settled, pusher at its start), and the episode's
/// generator after building it.
pub fn pile(seed: u64, index: u64) -> (BoxScene, Rng) {
    let mut rng = Rng::for_rollout(seed, index);
    let s = BoxScene::random(BoxParams::default(), &mut rng);
    (s, rng)
}

/// Episode `index` of `seed` of [`Protocol::Ours`]: the goal is the pile after [`EPISODE`]
/// steps, the first still, then at a speed drawn from U(-400, -100).
pub fn episode(seed: u64, index: u64) -> Episode {
    episode_of(Protocol::Ours, seed, index)
}

/// Episode `index` of `seed` under `protocol`.
pub fn episode_of(protocol: Protocol, seed: u64, index: u64) -> Episode {
    let (mut s, mut rng) = pile(seed, index);
    let steps = protocol.steps();
    let mut st = s.step(0.0);
    let goal_xdot = match protocol {
        Protocol::Ours => {
            let v = rng.uniform_f32(-400.0, -100.0);
            for _ in 1..steps {
                st = s.step(v);
            }
            v
        }
        Protocol::Authors => {
            let mut sum = 0.0;
            for _ in 1..steps {
                let v = s.random_xdot(&mut rng);
                sum += v;
                st = s.step(v);
            }
            sum / (steps - 1) as f32
        }
    };
    let vis = s.visible(&st);
    Episode {
        seed,
        index,
        goal_states: st,
        goal_vis: vis,
        goal_xdot,
        steps,
    }
}

/// The states of the boxes `vis` marks.
pub fn visible_states(states: &[[f32; 6]], vis: &[bool]) -> Vec<[f32; 6]> {
    states
        .iter()
        .zip(vis)
        .filter(|(_, v)| **v)
        .map(|(s, _)| *s)
        .collect()
}

/// An episode's outcome: the final Chamfer distance to the goal's visible boxes, every
/// box's position per step and the pusher's x per step.
#[derive(Clone, Debug)]
pub struct Outcome {
    /// Final Chamfer distance.
    pub chamfer: f64,
    /// Box positions per step.
    pub frames: Vec<Vec<[f32; 2]>>,
    /// Pusher x per step.
    pub pusher: Vec<f32>,
}

/// Runs episode `ep` with `ctl` against the simulated pile: the first step still, then
/// `ep.steps` - 1 steps at the controller's velocities (kept within the scene's range).
pub fn run_episode(ep: &Episode, ctl: &mut dyn BoxController) -> Result<Outcome, Error> {
    let (mut s, _) = pile(ep.seed, ep.index);
    let p = BoxParams::default();
    let mut st = s.step(0.0);
    let mut action = [s.pusher_x, 0.0];
    let (mut frames, mut pusher) = (Vec::new(), Vec::new());
    for t in 0..ep.steps {
        frames.push(st.iter().map(|b| [b[0], b[1]]).collect());
        pusher.push(s.pusher_x);
        if t + 1 == ep.steps {
            break;
        }
        let vis = s.visible(&st);
        let xdot = ctl.act(t, &st, &vis, action)?;
        let xdot = xdot.max(p.xdot[0]).min(p.xdot[1]);
        st = s.step(xdot);
        action = [s.pusher_x, xdot];
    }
    let vis = s.visible(&st);
    Ok(Outcome {
        chamfer: chamfer(&visible_states(&st, &vis), &ep.goal_visible()),
        frames,
        pusher,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::boxes::Constant;

    /// The goal is reproducible and the constant push of the goal's own speed reaches it.
    #[test]
    fn the_goal_speed_reaches_the_goal() {
        let ep = episode(5, 0);
        assert_eq!(ep.goal_states, episode(5, 0).goal_states);
        let out = run_episode(&ep, &mut Constant(ep.goal_xdot)).unwrap();
        assert!(out.chamfer < 1e-3, "chamfer {}", out.chamfer);
        let hold = run_episode(&ep, &mut Constant(0.0)).unwrap();
        assert!(
            hold.chamfer > 10.0,
            "holding still reaches the goal: {}",
            hold.chamfer
        );
    }
}

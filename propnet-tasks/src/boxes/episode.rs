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
    /// The pusher's x at the goal (after the goal's pushes).
    pub goal_pusher_x: f32,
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
        goal_pusher_x: s.pusher_x,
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

impl Outcome {
    /// How far from the goal's pusher the pusher ended: its final x minus
    /// [`Episode::goal_pusher_x`]. The pushes go towards -x, so a positive offset is a pusher
    /// that stopped short of where the goal's pushes left it, a negative one a pusher past it.
    pub fn pusher_offset(&self, ep: &Episode) -> f32 {
        self.pusher.last().map_or(0.0, |x| x - ep.goal_pusher_x)
    }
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
        assert_eq!(out.pusher_offset(&ep), 0.0);
        let hold = run_episode(&ep, &mut Constant(0.0)).unwrap();
        assert!(
            hold.chamfer > 10.0,
            "holding still reaches the goal: {}",
            hold.chamfer
        );
        let p = BoxParams::default();
        assert_eq!(hold.pusher_offset(&ep), p.pusher_x0 - ep.goal_pusher_x);
    }

    /// Under the authors' protocol the goal's pusher is where its random pushes left it: a
    /// constant push at their mean speed ends there too, holding still ends short by their
    /// whole travel.
    #[test]
    fn the_goal_pusher_is_where_the_goal_pushes_left_it() {
        let p = BoxParams::default();
        for i in 0..3 {
            let ep = episode_of(Protocol::Authors, 4300, i);
            let travel = ep.goal_xdot * (ep.steps - 1) as f32 * p.dt;
            assert!((ep.goal_pusher_x - (p.pusher_x0 + travel)).abs() < 1e-2);
            let mean = run_episode(&ep, &mut Constant(ep.goal_xdot)).unwrap();
            assert!(mean.pusher_offset(&ep).abs() < 1e-2);
            let hold = run_episode(&ep, &mut Constant(0.0)).unwrap();
            assert!((hold.pusher_offset(&ep) + travel).abs() < 1e-2);
            assert!(hold.pusher_offset(&ep) > 0.0, "the goal pushes towards -x");
        }
    }
}

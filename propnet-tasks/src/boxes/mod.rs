//! The box-pushing task (partial observation): push a pile so that the boxes a top-down
//! camera sees match a goal pile.
//!
//! The facts: the scene's parameters ([`BoxParams`]), capacities, the latent model's widths,
//! the graph of the visible boxes the encoder sees, and the Chamfer metric. The latent MPC
//! and the per-tick policy are in [`control`]; with `std`, the ground truth is
//! `sim::BoxScene` (rapier2d) and the episodes are `episode`.

use nalgebra::Vector2;
use propnet_core::{Error, Graph, GraphDims};

pub mod control;
#[cfg(feature = "std")]
pub mod episode;
#[cfg(feature = "std")]
pub mod sim;

pub use control::{
    BoxController, BoxEnsemble, BoxMpc, BoxPolicy, Constant, MpcMemory, MpcSettings,
};
#[cfg(feature = "std")]
pub use episode::{
    episode, episode_of, pile, run_episode, visible_states, Episode, Outcome, Protocol,
};
#[cfg(feature = "std")]
pub use sim::BoxScene;

/// Parameters of the box scene.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoxParams {
    /// Boxes.
    pub boxes: usize,
    /// Half side of a box.
    pub half: f32,
    /// Box mass.
    pub mass: f32,
    /// Friction coefficient (boxes, ground, pusher).
    pub friction: f32,
    /// Gravity (y).
    pub gravity: f32,
    /// Time step.
    pub dt: f32,
    /// Top of the ground.
    pub ground: f32,
    /// Pusher's start x.
    pub pusher_x0: f32,
    /// Pusher's half width and half height (its centre is at the pusher's x).
    pub pusher_half: [f32; 2],
    /// Range of the pusher's velocity per step.
    pub xdot: [f32; 2],
    /// Boxes are dropped at non-overlapping random points of this rectangle
    /// `[x0, x1, y0, y1]` (y above the ground).
    pub spawn: [f32; 4],
    /// Steps to let the dropped pile settle before recording.
    pub settle: usize,
    /// Visibility: another centre higher within this |dx| hides a box.
    pub occlusion_dx: f32,
}

impl Default for BoxParams {
    fn default() -> Self {
        Self {
            boxes: 20,
            half: 15.0,
            mass: 1.0,
            friction: 0.6,
            gravity: -900.0,
            dt: DT,
            ground: 10.0,
            pusher_x0: 500.0,
            pusher_half: [8.0, 150.0],
            xdot: [-600.0, 100.0],
            spawn: [340.0, 455.0, 20.0, 320.0],
            settle: 150,
            occlusion_dx: 18.0,
        }
    }
}

/// Boxes (object capacity).
pub const N: usize = 20;
/// Relations: every ordered pair of visible boxes, self-pairs included.
pub const R: usize = N * N;
/// Workspace arena floats (the published latent model's encoder needs 70,750 at 20 boxes;
/// the roller's gradient far less).
pub const F: usize = 73_728;
/// Latent width (the published latent model's).
pub const Z: usize = 100;
/// Roller history.
pub const H: usize = 5;
/// Steps of an episode; the goal is the pile after as many steps.
pub const EPISODE: usize = 40;
/// Steps of an episode of the authors' protocol (`Protocol::Authors`, with `std`): 100
/// pushes after the still first step.
pub const AUTHORS_EPISODE: usize = 101;
/// Time step (s).
pub const DT: f32 = 0.02;
/// Graph dimensions of a box graph: state `[x, y, angle, vx, vy, w]`, relation attribute 0.
pub const DIMS: GraphDims = GraphDims {
    attr: 0,
    state: 6,
    action: 0,
    rel_attr: 1,
};

/// The graph the encoder sees: the visible boxes' states, every ordered pair as a relation
/// (receiver-major, self-pairs included), relation attribute 0.
pub fn graph(visible: &[[f32; 6]]) -> Result<Graph<N, R>, Error> {
    let mut g = Graph::new(DIMS)?;
    for s in visible {
        g.add_object(s, &[], &[])?;
    }
    for i in 0..visible.len() {
        for j in 0..visible.len() {
            g.add_relation(i, j, &[0.0])?;
        }
    }
    Ok(g)
}

/// The states of the boxes `vis` marks, in a fixed array (the first `count` rows; at most
/// [`N`]), and `count`.
pub fn visible_rows(states: &[[f32; 6]], vis: &[bool]) -> ([[f32; 6]; N], usize) {
    let mut rows = [[0f32; 6]; N];
    let mut n = 0;
    for (s, _) in states.iter().zip(vis).filter(|(_, v)| **v) {
        if let Some(r) = rows.get_mut(n) {
            *r = *s;
            n += 1;
        }
    }
    (rows, n)
}

/// Chamfer distance between the positions of two sets of boxes: the mean distance from each
/// box of `a` to the nearest of `b`, plus the same from `b` to `a` (infinite if either set
/// is empty).
pub fn chamfer(a: &[[f32; 6]], b: &[[f32; 6]]) -> f64 {
    if a.is_empty() || b.is_empty() {
        return f64::INFINITY;
    }
    let xy = |b: &[f32; 6]| Vector2::new(b[0], b[1]);
    let one = |p: &[[f32; 6]], q: &[[f32; 6]]| {
        p.iter()
            .map(|x| {
                q.iter()
                    .map(|y| (xy(x) - xy(y)).cast::<f64>().norm())
                    .fold(f64::INFINITY, f64::min)
            })
            .sum::<f64>()
            / p.len() as f64
    };
    one(a, b) + one(b, a)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Chamfer distance: zero for equal sets, symmetric, the mean nearest distances.
    #[test]
    fn chamfer_is_the_sum_of_mean_nearest_distances() {
        let b = |x: f32, y: f32| [x, y, 0.0, 0.0, 0.0, 0.0];
        let a = [b(0.0, 0.0), b(10.0, 0.0)];
        let c = [b(0.0, 3.0)];
        assert_eq!(chamfer(&a, &a), 0.0);
        // a -> c: 3 and sqrt(109); c -> a: 3.
        let want = (3.0 + libm::sqrt(109.0)) / 2.0 + 3.0;
        assert!((chamfer(&a, &c) - want).abs() < 1e-9);
        assert_eq!(chamfer(&a, &c), chamfer(&c, &a));
        assert!(chamfer(&a, &[]).is_infinite());
    }
}

//! The cradle task (paper §5.2): choose the left ball's release angle so that the right ball
//! peaks at a target height.
//!
//! The facts: the scene's parameters ([`CradleParams`]), capacities, the graph's feature
//! lengths and relations, and the graph the core sees at rest with the left ball raised
//! ([`start_graph`]). The planner and the per-tick policy are in [`control`]; with `std`, the
//! ground truth is `sim::Cradle`.

use propnet_core::{Error, Graph, GraphDims};

pub mod control;
#[cfg(feature = "std")]
pub mod sim;

pub use control::{
    is_divergence, AnglePlanner, CostSettings, CradleCommand, CradlePolicy, HeightReading,
    McuAnglePlanner, McuCradlePolicy, McuMemory, Memory,
};
#[cfg(feature = "std")]
pub use sim::{true_peak, Cradle};

/// Objects: 5 balls, then their anchors.
pub const N: usize = 10;
/// Relations: neighbouring balls both ways, and each ball with its anchor both ways.
pub const R: usize = 18;
/// Workspace arena floats (the published cradle PropNet's gradient calls need 48,232).
pub const F: usize = 65_536;
/// Workspace arena floats of the microcontroller configuration (`models/cradle-mcu.pnb`'s
/// gradient calls need 5,768).
pub const MCU_F: usize = 6_144;
/// Checkpoints of the microcontroller configuration's rollout.
pub const MCU_CHECKPOINTS: usize = 40;
/// Steps per checkpoint of the microcontroller configuration's rollout
/// ([`MCU_CHECKPOINTS`] × [`MCU_SEGMENT`] = [`HORIZON`]).
pub const MCU_SEGMENT: usize = 25;
/// Steps of a planning rollout: the right ball peaks before step 1000 for every angle up to
/// 90°.
pub const HORIZON: usize = 1000;
const _: () = assert!(MCU_CHECKPOINTS * MCU_SEGMENT == HORIZON);
/// Time step (s).
pub const DT: f64 = 0.001;
/// Graph dimensions: attributes `[ball, anchor]`, state `[x, y, vx, vy]`.
pub const DIMS: GraphDims = GraphDims {
    attr: 2,
    state: 4,
    action: 0,
    rel_attr: 1,
};

/// Parameters of the cradle (defaults: the original scene).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CradleParams {
    /// Number of balls.
    pub balls: usize,
    /// Ball radius.
    pub radius: f64,
    /// Ball mass.
    pub mass: f64,
    /// Pin length.
    pub length: f64,
    /// x of the first anchor.
    pub anchor_x0: f64,
    /// Spacing of the anchors (= 2 radius: balls touch at rest).
    pub spacing: f64,
    /// y of the anchors.
    pub anchor_y: f64,
    /// Gravity (downwards, positive).
    pub gravity: f64,
    /// Restitution of a ball-ball contact (the product of the two shapes' elasticities).
    pub restitution: f64,
    /// Time step.
    pub dt: f64,
    /// Solver iterations per step.
    pub iterations: usize,
}

impl CradleParams {
    /// Anchor of ball `k`.
    pub fn anchor(&self, k: usize) -> [f64; 2] {
        [self.anchor_x0 + self.spacing * k as f64, self.anchor_y]
    }

    /// Position of ball `k` at pendulum angle `phi` (0 = hanging; negative = to the left).
    pub fn ball(&self, k: usize, phi: f64) -> [f64; 2] {
        let a = self.anchor(k);
        [
            a[0] + self.length * libm::sin(phi),
            a[1] - self.length * libm::cos(phi),
        ]
    }
}

impl Default for CradleParams {
    fn default() -> Self {
        Self {
            balls: 5,
            radius: 25.0,
            mass: 10.0,
            length: 250.0,
            anchor_x0: -100.0,
            spacing: 50.0,
            anchor_y: 125.0,
            gravity: 4000.0,
            restitution: 0.999_999_9 * 0.999_999_9,
            dt: DT,
            iterations: 10,
        }
    }
}

/// The cradle's 18 relations `(receiver, sender)`: ball-anchor both ways, then neighbouring
/// balls both ways, in the authors' order.
pub fn relations() -> impl Iterator<Item = (usize, usize)> {
    let anchors = (0..5).flat_map(|k| [(k, k + 5), (k + 5, k)]);
    anchors.chain((0..4).flat_map(|k| [(k, k + 1), (k + 1, k)]))
}

/// The cradle graph with every object at the origin: balls, then anchors, and
/// [`relations`].
pub fn graph() -> Result<Graph<N, R>, Error> {
    let mut g = Graph::new(DIMS)?;
    for _ in 0..N {
        g.add_object(&[0.0; 4], &[0.0; 2], &[])?;
    }
    for (r, s) in relations() {
        g.add_relation(r, s, &[0.0])?;
    }
    Ok(g)
}

/// The cradle graph at rest with the left ball raised by `theta` radians, and the derivative
/// of the left ball's position with respect to `theta`.
pub fn start_graph(theta: f64) -> Result<(Graph<N, R>, [f64; 2]), Error> {
    let p = CradleParams::default();
    let mut g = graph()?;
    let nb = p.balls;
    for k in 0..nb {
        // The ground truth's angle: degrees and back, as `sim::Cradle::new` takes it.
        let phi = if k == 0 {
            -theta.to_degrees().to_radians()
        } else {
            0.0
        };
        let q = p.ball(k, phi);
        g.set_state(k, &[q[0] as f32, q[1] as f32, 0.0, 0.0])?;
        g.set_attr(k, &[1.0, 0.0])?;
        let a = p.anchor(k);
        g.set_state(nb + k, &[a[0] as f32, a[1] as f32, 0.0, 0.0])?;
        g.set_attr(nb + k, &[0.0, 1.0])?;
    }
    // Ball 0 at (ax - l sin theta, ay - l cos theta).
    let dpos = [-p.length * libm::cos(theta), p.length * libm::sin(theta)];
    Ok((g, dpos))
}

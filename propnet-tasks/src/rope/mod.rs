//! The rope task (paper §5.3): move the rope to a goal configuration by impulses on the two
//! masses at its free end.
//!
//! The facts every side shares: the scene's parameters ([`RopeParams`]), the object and
//! relation capacities, the graph's feature lengths, the relation topology ([`relations`],
//! [`RopeGraph`]) and the core graph built from them ([`rope_graph`]). The controllers are
//! in [`control`] (no_std); with `std`, the ground-truth rope is `sim::Rope` and the
//! episodes are `episode`.

use nalgebra::Vector2;
use propnet_core::blob::Relations;
use propnet_core::graph::MAX_STATE;
use propnet_core::{Error, Graph, GraphDims, Model};

pub mod control;
#[cfg(feature = "std")]
pub mod episode;
#[cfg(feature = "std")]
pub mod sim;

pub use control::{
    mpc_memory_bytes, McuRopeMpc, MpcMemory, MpcSettings, Pd, RopeController, RopeGoal, RopeMpc,
};
#[cfg(feature = "std")]
pub use episode::{episode, episode_of, run_episode, sense, Episode};
#[cfg(feature = "std")]
pub use sim::Rope;

/// Object capacity: up to 20 masses and 2 cylinders.
pub const N: usize = 22;
/// Relation capacity: 20² + 2·20 + 2·19 + 2·18 at 20 masses.
pub const R: usize = 514;
/// The most masses a rope graph holds.
pub const MAX_MASSES: usize = N - 2;
/// Planning horizon (steps of 0.02 s).
pub const HORIZON: usize = 10;
/// Planning horizon of the microcontroller configuration: its tick (one Adam iteration with
/// the chain-graph rope model, the plan kept unevaluated) fits 50 Hz on a 168 MHz Cortex-M4F
/// (record `firmware-cycles` in `docs/RESULTS.md`).
pub const MCU_HORIZON: usize = 3;
/// Masses of the rope in the microcontroller configuration (the paper's rope).
pub const MCU_MASSES: usize = 15;
/// Objects of the microcontroller configuration's graph: the masses and 2 cylinders.
pub const MCU_N: usize = MCU_MASSES + 2;
/// Relations of the microcontroller configuration's chain graph.
pub const MCU_R: usize = RopeGraph::Chain.count(MCU_MASSES);
/// Workspace floats of the microcontroller configuration (the chain-graph rope models'
/// gradient calls at [`MCU_N`] objects, [`MCU_R`] relations).
pub const MCU_F: usize = 12_288;
/// Adam's step of the microcontroller configuration (impulse units; chosen on the episodes
/// of seed 2020 among 10, 20, 30, 40, 60; evaluation uses seed 2019).
pub const MCU_LR: f32 = 40.0;
/// Time step (s).
pub const DT: f64 = 0.02;
/// Steps of an episode (0.8 s).
pub const EPISODE: usize = 40;
/// Steps of random forces that make the goal.
pub const GOAL_STEPS: usize = 40;
/// Steps of an episode of the authors' protocol ([`Protocol::Authors`]); its goal is made by
/// as many steps of their random forces.
pub const AUTHORS_EPISODE: usize = 100;
/// Bound of the authors' per-mass force increments, U(-12, 12) per coordinate.
pub const AUTHORS_FORCE: f64 = 12.0;

/// How a rope episode is made.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Protocol {
    /// [`EPISODE`] steps; the goal after [`GOAL_STEPS`] steps of the datasets' random
    /// impulses (running sums along the rope of normal increments).
    #[default]
    Ours,
    /// The authors' released MPC's: [`AUTHORS_EPISODE`] steps; the goal after as many steps
    /// of impulses whose value on mass k is the running sum along the rope of U(-12, 12) per
    /// coordinate, redrawn every step.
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
/// Warm-up steps of the random initial rope, as in the datasets.
pub const WARMUP: usize = 5;
/// Largest impulse component on a controlled mass (actuator saturation).
pub const IMPULSE_MAX: f32 = 60.0;
/// Workspace floats of the rope MPC (gradient calls at 22 objects / 514 relations).
pub const MPC_F: usize = 196_608;
/// The rope's safe action: no impulse.
pub const SAFE: [[f32; 2]; 2] = [[0.0; 2]; 2];

/// The rope graph's feature lengths: attributes `[moving, fixed, radius]`, state
/// `[x, y, vx, vy]`, action `[ix, iy]`, relation one-hot `[collision, one-hop, two-hop]`.
pub const DIMS: GraphDims = GraphDims {
    attr: 3,
    state: 4,
    action: 2,
    rel_attr: 3,
};

/// Parameters of the rope scene (defaults: the original scene).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RopeParams {
    /// Number of masses (10..=20 for the generalisation experiment; 15 in the paper).
    pub masses: usize,
    /// Radius of a mass.
    pub radius: f64,
    /// Mass of a mass.
    pub mass: f64,
    /// Spring stiffness.
    pub stiffness: f64,
    /// Spring damping.
    pub damping: f64,
    /// Rest length between neighbours (second neighbours: twice this).
    pub rest: f64,
    /// Time step.
    pub dt: f64,
    /// Solver iterations.
    pub iterations: usize,
    /// Penetration allowed before position correction.
    pub slop: f64,
    /// Fraction of the penetration corrected per step.
    pub bias: f64,
    /// Std of the per-mass impulse increments (actions are their cumulative sum along the rope).
    pub impulse_std: f64,
    /// Largest turn between successive segments of a random initial rope (radians).
    pub bend: f64,
}

impl Default for RopeParams {
    fn default() -> Self {
        let dt = DT;
        Self {
            masses: 15,
            radius: 5.0,
            mass: 1.0,
            stiffness: 100.0,
            damping: 50.0,
            rest: 10.0,
            dt,
            iterations: 10,
            slop: 0.1,
            bias: 1.0 - libm::pow(libm::pow(0.9, 60.0), dt),
            impulse_std: 8.6,
            bend: 1.05,
        }
    }
}

/// The rope's relations `(receiver, sender, type)` for `m` masses and 2 cylinders (objects
/// `m`, `m + 1`); type 0 collision, 1 one-hop, 2 two-hop, in the authors' order:
/// mass-cylinder pairs, every mass-mass pair (self-pairs included), one-hop springs both
/// ways, two-hop springs both ways.
pub fn relations(m: usize) -> impl Iterator<Item = (usize, usize, usize)> {
    let cylinders = (0..m).flat_map(move |i| [(i, m, 0), (i, m + 1, 0)]);
    let pairs = (0..m).flat_map(move |i| (0..m).map(move |j| (i, j, 0)));
    let one = (0..m.saturating_sub(1)).flat_map(|i| [(i, i + 1, 1), (i + 1, i, 1)]);
    let two = (0..m.saturating_sub(2)).flat_map(|i| [(i, i + 2, 2), (i + 2, i, 2)]);
    cylinders.chain(pairs).chain(one).chain(two)
}

/// Which of the rope's relations a graph holds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RopeGraph {
    /// The authors' graph: every mass-mass pair (self-pairs included) and every
    /// mass-cylinder pair as collision candidates, one-hop and two-hop springs
    /// (`m² + 6m - 6` relations: 309 at 15 masses).
    #[default]
    Full,
    /// The chain: the springs and the mass-cylinder collision candidates only (`6m - 6`
    /// relations: 84 at 15 masses). Masses three or more apart along the rope never
    /// interact; a mass touching its one- or two-hop neighbour does so through the spring
    /// relation of that pair.
    Chain,
}

impl RopeGraph {
    /// Whether this graph holds relation `(receiver, sender, type)` of [`relations`]`(m)`.
    pub fn keeps(self, _receiver: usize, sender: usize, kind: usize, m: usize) -> bool {
        match self {
            RopeGraph::Full => true,
            RopeGraph::Chain => kind != 0 || sender >= m,
        }
    }

    /// The number of relations at `m` masses.
    pub const fn count(self, m: usize) -> usize {
        let springs = 2 * m.saturating_sub(1) + 2 * m.saturating_sub(2);
        match self {
            RopeGraph::Full => 2 * m + m * m + springs,
            RopeGraph::Chain => 2 * m + springs,
        }
    }

    /// The relation layout this graph is, as a blob records it.
    pub const fn layout(self) -> Relations {
        match self {
            RopeGraph::Full => Relations::Full,
            RopeGraph::Chain => Relations::Chain,
        }
    }
}

impl core::str::FromStr for RopeGraph {
    type Err = &'static str;
    fn from_str(s: &str) -> Result<Self, &'static str> {
        match s {
            "full" => Ok(RopeGraph::Full),
            "chain" => Ok(RopeGraph::Chain),
            _ => Err("rope graph: expected full or chain"),
        }
    }
}

impl core::fmt::Display for RopeGraph {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(match self {
            RopeGraph::Full => "full",
            RopeGraph::Chain => "chain",
        })
    }
}

/// The relations of `graph` at `m` masses, in the order of [`relations`].
pub fn relations_of(m: usize, graph: RopeGraph) -> impl Iterator<Item = (usize, usize, usize)> {
    relations(m).filter(move |&(r, s, t)| graph.keeps(r, s, t, m))
}

/// The rope graph to build for `model`: `flag` when given (refused with
/// [`Error::GraphRelations`] if the blob records another layout), else the layout the blob
/// records ([`RopeGraph::Full`] for a blob that records none).
pub fn graph_for(model: &Model<'_>, flag: Option<RopeGraph>) -> Result<RopeGraph, Error> {
    match (flag, model.spec().relations) {
        (Some(g), _) => model.check_relations(g.layout()).map(|()| g),
        (None, Relations::Chain) => Ok(RopeGraph::Chain),
        (None, Relations::Full | Relations::Unrecorded) => Ok(RopeGraph::Full),
    }
}

/// The core graph of a rope of `m` masses (mass 0 pinned) and two cylinders of radii
/// `cyl_radius`, every radius attribute multiplied by `radius_scale`, with the relations of
/// `graph`; zero states. A rope beyond the graph's capacities is refused by the graph.
pub fn rope_graph<const NN: usize, const RR: usize>(
    m: usize,
    cyl_radius: [f32; 2],
    radius_scale: f32,
    graph: RopeGraph,
) -> Result<Graph<NN, RR>, Error> {
    const ONE_HOT: [[f32; 3]; 3] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    let mut g = Graph::new(DIMS)?;
    let r = RopeParams::default().radius as f32;
    for k in 0..m {
        let a = if k == 0 { [0.0, 1.0, r] } else { [1.0, 0.0, r] };
        g.add_object(&[0.0; 4], &[a[0], a[1], a[2] * radius_scale], &[0.0; 2])?;
    }
    for c in cyl_radius {
        g.add_object(&[0.0; 4], &[0.0, 1.0, c * radius_scale], &[0.0; 2])?;
    }
    for (rv, sd, t) in relations_of(m, graph) {
        g.add_relation(rv, sd, ONE_HOT.get(t).map_or(&[][..], |h| &h[..]))?;
    }
    Ok(g)
}

/// The task metric: mean over masses and coordinates of the squared distance to the goal.
pub fn goal_mse(pos: &[[f64; 2]], goal: &[[f64; 2]]) -> f64 {
    let n = pos.len().min(goal.len()).max(1);
    pos.iter()
        .zip(goal)
        .map(|(p, g)| (Vector2::from(*p) - Vector2::from(*g)).norm_squared())
        .sum::<f64>()
        / (2 * n) as f64
}

/// One state row of the sensor: a mass's `[x, y, vx, vy]` or a cylinder's `[x, y, 0, 0]`.
pub fn state_row(x: f64, y: f64, vx: f64, vy: f64) -> [f32; MAX_STATE] {
    let mut r = [0f32; MAX_STATE];
    r[..4].copy_from_slice(&[x as f32, y as f32, vx as f32, vy as f32]);
    r
}

#[cfg(all(test, feature = "std"))]
mod tests {
    use super::*;
    use std::vec::Vec;

    fn relations_of(m: usize, graph: RopeGraph) -> Vec<(usize, usize, usize)> {
        super::relations_of(m, graph).collect()
    }

    fn relations(m: usize) -> Vec<(usize, usize, usize)> {
        super::relations(m).collect()
    }

    #[test]
    fn the_chain_graph_keeps_springs_and_cylinder_contacts_only() {
        for m in [3, 10, 15, 20] {
            let full = relations_of(m, RopeGraph::Full);
            let chain = relations_of(m, RopeGraph::Chain);
            assert_eq!(full, relations(m));
            assert_eq!(full.len(), RopeGraph::Full.count(m));
            assert_eq!(chain.len(), RopeGraph::Chain.count(m));
            assert_eq!(chain.len(), 6 * m - 6);
            // Every chain relation is a spring or a mass-cylinder pair, in the full order.
            let mut it = full.iter();
            for c in &chain {
                assert!(c.2 != 0 || c.1 >= m, "{c:?}");
                assert!(it.any(|f| f == c), "{c:?} out of order");
            }
        }
        assert_eq!(RopeGraph::Full.count(15), 309);
        // Degenerate ropes neither panic nor wrap.
        for m in [0, 1, 2] {
            assert_eq!(
                relations_of(m, RopeGraph::Full).len(),
                RopeGraph::Full.count(m)
            );
            assert_eq!(
                relations_of(m, RopeGraph::Chain).len(),
                RopeGraph::Chain.count(m)
            );
        }
        assert_eq!("chain".parse::<RopeGraph>(), Ok(RopeGraph::Chain));
        assert!("sparse".parse::<RopeGraph>().is_err());
    }
}

//! The three scenes' graph layouts: dimensions, object order and relations, as the
//! published PropNet scenes define them.

use crate::error::{HostError, Result};
use propnet_core::{Graph, GraphDims};

/// The scenes of the paper.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "lowercase")]
pub enum Scene {
    /// Newton's cradle: 5 balls (objects 0-4), their anchors (5-9).
    Cradle,
    /// Rope: 15 masses (0 pinned), then 2 cylinders.
    Rope,
    /// Box pushing, partially observed.
    Box,
}

/// Cradle capacities.
pub const CRADLE_N: usize = propnet_tasks::cradle::N;
/// Cradle relations.
pub const CRADLE_R: usize = propnet_tasks::cradle::R;
/// Rope capacities (length up to 20 masses + 2 cylinders).
pub const ROPE_N: usize = propnet_tasks::rope::N;
/// Relations of the longest rope (20 masses).
pub const ROPE_R: usize = propnet_tasks::rope::R;
/// Box capacities: 20 boxes.
pub const BOX_N: usize = propnet_tasks::boxes::N;
/// All ordered pairs of 20 boxes.
pub const BOX_R: usize = propnet_tasks::boxes::R;

impl Scene {
    /// Graph dimensions of the scene.
    pub fn dims(self) -> GraphDims {
        match self {
            Scene::Cradle => propnet_tasks::cradle::DIMS,
            Scene::Rope => propnet_tasks::rope::DIMS,
            Scene::Box => propnet_tasks::boxes::DIMS,
        }
    }

    /// Time step of the scene.
    pub fn dt(self) -> f32 {
        match self {
            Scene::Cradle => propnet_tasks::cradle::DT as f32,
            Scene::Rope => propnet_tasks::rope::DT as f32,
            Scene::Box => propnet_tasks::boxes::DT,
        }
    }

    /// Name used in file names.
    pub fn name(self) -> &'static str {
        match self {
            Scene::Cradle => "cradle",
            Scene::Rope => "rope",
            Scene::Box => "box",
        }
    }
}

pub use propnet_tasks::cradle::relations as cradle_relations;
pub use propnet_tasks::rope::relations_of as rope_relations_list;
pub use propnet_tasks::RopeGraph;

/// Builds a graph of `n` objects (zero features) with the given relations.
pub fn graph_with<const N: usize, const R: usize>(
    dims: GraphDims,
    n: usize,
    rels: &[(usize, usize, &[f32])],
) -> Result<Graph<N, R>> {
    let mut g = Graph::new(dims)?;
    let z = [0f32; 8];
    for _ in 0..n {
        g.add_object(&z[..dims.state], &z[..dims.attr], &z[..dims.action])?;
    }
    for &(r, s, a) in rels {
        g.add_relation(r, s, a)?;
    }
    Ok(g)
}

/// An empty cradle graph (10 objects, 18 relations, zero states).
pub fn cradle_graph() -> Result<Graph<CRADLE_N, CRADLE_R>> {
    Ok(propnet_tasks::cradle::graph()?)
}

/// The rope graph to build for `model` in `scene`: for the rope, `flag` or the layout the
/// blob records (`propnet_tasks::rope::graph_for`, which refuses a contradiction);
/// other scenes have one layout, and `flag` does not apply.
pub fn rope_graph_for(
    model: &propnet_core::Model<'_>,
    scene: Scene,
    flag: Option<RopeGraph>,
) -> Result<RopeGraph> {
    Ok(match scene {
        Scene::Rope => propnet_tasks::rope::graph_for(model, flag)?,
        _ => RopeGraph::Full,
    })
}

/// An empty rope graph of `masses` masses plus 2 cylinders, with the relations of `graph`.
pub fn rope_graph(masses: usize, graph: RopeGraph) -> Result<Graph<ROPE_N, ROPE_R>> {
    if !(3..=20).contains(&masses) {
        return Err(HostError::Input(format!(
            "rope length {masses}: must be 3..=20"
        )));
    }
    const ONE_HOT: [[f32; 3]; 3] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    let rels: Vec<_> = rope_relations_list(masses, graph)
        .map(|(r, s, t)| (r, s, &ONE_HOT[t][..]))
        .collect();
    graph_with(Scene::Rope.dims(), masses + 2, &rels)
}

/// A box graph over `n` visible boxes: every ordered pair, self-pairs included,
/// receiver-major, relation attribute 0.
pub fn box_graph(n: usize) -> Result<Graph<BOX_N, BOX_R>> {
    let zero: &[f32] = &[0.0];
    let mut rels = Vec::new();
    for i in 0..n {
        for j in 0..n {
            rels.push((i, j, zero));
        }
    }
    graph_with(Scene::Box.dims(), n, &rels)
}

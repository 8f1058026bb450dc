//! The model spec stored in a blob header: kind, propagation steps, input layout,
//! normalisation statistics and the layer table, and its validation.

use crate::error::{Error, Result};
use crate::graph::{MAX_ACTION, MAX_ATTR, MAX_REL_ATTR, MAX_STATE};
use heapless::Vec;
use serde::{Deserialize, Serialize};

/// Most MLPs a model may have (Vanilla PropNet with L steps has 2L + 1).
pub const MAX_MLPS: usize = 24;
/// Most layers a model may have in all.
pub const MAX_LAYERS: usize = 64;
/// Widest layer input or output.
pub const MAX_WIDTH: usize = 4096;
/// Most propagation steps.
pub const MAX_STEPS: usize = 11;
/// Longest roller history.
pub const MAX_HISTORY: usize = 16;

/// Which network a blob holds. The MLPs of the layer table are, in order:
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum ModelKind {
    /// Interaction Network (L = 1): `[relation, object]`; the object MLP outputs the prediction.
    Interaction,
    /// Vanilla PropNet (eq. 3): `[relation_1, object_1, ..., relation_L, object_L, predictor]`,
    /// each step on the raw inputs and the previous step's effects.
    VanillaPropNet,
    /// PropNet (eq. 5): `[object_encoder, relation_encoder, relation_propagator,
    /// object_propagator, predictor]`, propagators shared across steps, residual objects.
    PropNet,
    /// The partial-observation model (box pushing): an encoder PropNet module (5 MLPs,
    /// `steps` steps), a decoder PropNet module (5 MLPs, `decoder_steps`), then the roller MLP.
    PartialObs,
}

/// Input layout. The object input of the dynamics kinds is `[attr, state, action]`
/// (normalised); for [`ModelKind::PartialObs`] it is `[attr, state]` and the action (one per
/// step, not per object) goes to the roller.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Dims {
    /// Per-object attributes.
    pub attr: u8,
    /// Per-object state.
    pub state: u8,
    /// Per-object action (dynamics kinds) or per-step action (partial observation).
    pub action: u8,
    /// Per-relation attributes (not normalised).
    pub rel_attr: u8,
    /// Position coordinates: the state is `[position (pos), velocity (pos)]` for the
    /// dynamics kinds, whose output is the normalised next velocity. 0 for partial observation.
    pub pos: u8,
}

/// Mean and standard deviation of one input feature: `x_norm = (x - mean) / std`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Stat {
    /// Mean.
    pub mean: f32,
    /// Standard deviation (> 0; a zero std is stored as 1).
    pub std: f32,
}

/// Normalisation statistics, one row per feature. The velocity rows of `state` also
/// de-normalise the dynamics output.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Norm {
    /// One per attribute.
    pub attr: Vec<Stat, MAX_ATTR>,
    /// One per state feature.
    pub state: Vec<Stat, MAX_STATE>,
    /// One per action feature.
    pub action: Vec<Stat, MAX_ACTION>,
}

/// One dense layer of the table: `y = x · W + b`, W `(n_in, n_out)`, then ReLU if `relu`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct LayerSpec {
    /// Input width.
    pub n_in: u16,
    /// Output width.
    pub n_out: u16,
    /// ReLU after the layer.
    pub relu: bool,
}

/// Which relations of its scene the model's graphs held in training. The core runs any
/// graph it is given; a host builds the layout this names, and refuses to run the model on
/// graphs of another (a model trained on one layout predicts nonsense on the other).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Relations {
    /// Not recorded: every blob of format version 1. The host chooses.
    Unrecorded,
    /// The scene's full relation set, as the authors' graphs have it (rope: every
    /// mass-mass and mass-cylinder pair, and the one- and two-hop springs).
    Full,
    /// The rope's chain: its springs and mass-cylinder collision candidates only.
    Chain,
}

impl Relations {
    /// The layout's name as the command lines spell it (`unrecorded`, `full`, `chain`).
    pub const fn name(self) -> &'static str {
        match self {
            Relations::Unrecorded => "unrecorded",
            Relations::Full => "full",
            Relations::Chain => "chain",
        }
    }
}

impl core::fmt::Display for Relations {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.name())
    }
}

/// Everything a blob says about its model besides the weights.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelSpec {
    /// The network.
    pub kind: ModelKind,
    /// Propagation steps L (1 for [`ModelKind::Interaction`]; the encoder's for partial obs).
    pub steps: u8,
    /// Decoder propagation steps (partial observation only, else 0).
    pub decoder_steps: u8,
    /// Roller history window (partial observation only, else 0).
    pub history: u8,
    /// Input layout.
    pub dims: Dims,
    /// Integration time step (dynamics kinds): `p' = p + v' dt`.
    pub dt: f32,
    /// Normalisation statistics.
    pub norm: Norm,
    /// Number of layers of each MLP, in the kind's order.
    pub mlps: Vec<u8, MAX_MLPS>,
    /// Every layer, MLP after MLP.
    pub layers: Vec<LayerSpec, MAX_LAYERS>,
    /// The relation layout of the training graphs (format version 2; version 1 blobs
    /// read as [`Relations::Unrecorded`]).
    pub relations: Relations,
}

/// The widths a PropNet module's wiring fixes, derived during validation.
#[derive(Debug, Clone, Copy)]
pub(crate) struct ModuleIo {
    /// Object input width.
    pub d: usize,
    /// Relation attribute width.
    pub ra: usize,
    /// Output width per object.
    pub out: usize,
}

impl ModelSpec {
    /// `(first layer, layer count)` of MLP `m` in the layer table. Only meaningful after
    /// [`ModelSpec::validate`] succeeded.
    pub fn mlp_range(&self, m: usize) -> (usize, usize) {
        let start: usize = self.mlps.iter().take(m).map(|&c| c as usize).sum();
        (start, self.mlps.get(m).map_or(0, |&c| c as usize))
    }

    /// The first and the last layer of MLP `m` (`None` for an empty or missing MLP).
    fn mlp_ends(&self, m: usize) -> Option<(&LayerSpec, &LayerSpec)> {
        let (s, c) = self.mlp_range(m);
        let layers = self.layers.get(s..s + c)?;
        Some((layers.first()?, layers.last()?))
    }

    fn mlp_in_out(&self, m: usize) -> (usize, usize) {
        self.mlp_ends(m)
            .map_or((0, 0), |(a, b)| (a.n_in as usize, b.n_out as usize))
    }

    fn expect_in(&self, m: usize, expected: usize) -> Result<()> {
        let (s, _) = self.mlp_range(m);
        let found = self.mlp_ends(m).map_or(0, |(a, _)| a.n_in as u32);
        if found as usize != expected {
            return Err(Error::BlobShape {
                layer: s as u16,
                expected: expected as u32,
                found,
            });
        }
        Ok(())
    }

    fn expect_out(&self, m: usize, expected: usize) -> Result<()> {
        let (s, c) = self.mlp_range(m);
        let found = self.mlp_ends(m).map_or(0, |(_, b)| b.n_out as u32);
        if found as usize != expected {
            return Err(Error::BlobShape {
                layer: (s + c - 1) as u16,
                expected: expected as u32,
                found,
            });
        }
        Ok(())
    }

    /// Number of MLPs the kind requires.
    pub fn mlp_count(&self) -> usize {
        let l = self.steps as usize;
        match self.kind {
            ModelKind::Interaction => 2,
            ModelKind::VanillaPropNet => 2 * l + 1,
            ModelKind::PropNet => 5,
            ModelKind::PartialObs => 11,
        }
    }

    /// Object input width of the (first) module.
    pub fn object_input(&self) -> usize {
        let d = self.dims;
        match self.kind {
            ModelKind::PartialObs => d.attr as usize + d.state as usize,
            _ => d.attr as usize + d.state as usize + d.action as usize,
        }
    }

    /// The dimensions of the graphs this model runs on (a partial-observation model's
    /// action is per step, fed to the roller, so its graphs carry none).
    pub fn graph_dims(&self) -> crate::graph::GraphDims {
        let d = self.dims;
        crate::graph::GraphDims {
            attr: d.attr as usize,
            state: d.state as usize,
            action: if self.kind == ModelKind::PartialObs {
                0
            } else {
                d.action as usize
            },
            rel_attr: d.rel_attr as usize,
        }
    }

    /// The normalisation of the velocity state components (`state[pos..2 pos]`), which also
    /// de-normalises a dynamics model's output; unit statistics past them.
    pub fn velocity_stats(&self) -> [Stat; crate::graph::MAX_STATE] {
        let pos = self.dims.pos as usize;
        let mut vel = [Stat {
            mean: 0.0,
            std: 1.0,
        }; crate::graph::MAX_STATE];
        for (v, s) in vel
            .iter_mut()
            .zip(self.norm.state.iter().skip(pos).take(pos))
        {
            *v = *s;
        }
        vel
    }

    /// Width of the per-object output: the normalised velocity (dynamics kinds) or the
    /// normalised decoded state (partial observation).
    pub fn output_width(&self) -> usize {
        match self.kind {
            ModelKind::PartialObs => self.dims.state as usize,
            _ => self.dims.pos as usize,
        }
    }

    /// Latent width of a partial-observation model (its encoder's output), else 0.
    pub fn latent_width(&self) -> usize {
        match self.kind {
            ModelKind::PartialObs if self.mlps.len() == 11 => self.mlp_in_out(4).1,
            _ => 0,
        }
    }

    /// PropNet-module check for MLPs `m..m+5`.
    fn check_propnet_module(&self, m: usize, io: ModuleIo) -> Result<()> {
        let (_, wco) = self.mlp_in_out(m);
        let (_, wcr) = self.mlp_in_out(m + 1);
        let (_, ee) = self.mlp_in_out(m + 2);
        let (_, e) = self.mlp_in_out(m + 3);
        self.expect_in(m, io.d)?;
        self.expect_in(m + 1, 2 * io.d + io.ra)?;
        self.expect_in(m + 2, wcr + 2 * e)?;
        self.expect_in(m + 3, wco + ee)?;
        self.expect_in(m + 4, e)?;
        self.expect_out(m + 4, io.out)
    }

    /// Checks everything the core relies on and returns the number of weight floats.
    pub fn validate(&self) -> Result<usize> {
        let spec = |what| Err(Error::BlobSpec { what });
        let d = self.dims;
        if d.attr as usize > MAX_ATTR
            || d.state as usize > MAX_STATE
            || d.action as usize > MAX_ACTION
            || d.rel_attr as usize > MAX_REL_ATTR
        {
            return spec("input dimensions exceed the crate limits");
        }
        if self.norm.attr.len() != d.attr as usize
            || self.norm.state.len() != d.state as usize
            || self.norm.action.len() != d.action as usize
        {
            return spec("normalisation rows do not match the input dimensions");
        }
        let stats = self
            .norm
            .attr
            .iter()
            .chain(&self.norm.state)
            .chain(&self.norm.action);
        for s in stats {
            if !s.mean.is_finite() || !s.std.is_finite() || s.std <= 0.0 {
                return Err(Error::BlobNotFinite {
                    what: "normalisation statistics",
                });
            }
        }
        let l = self.steps as usize;
        if l == 0 || l > MAX_STEPS {
            return spec("propagation steps must be 1..=11");
        }
        match self.kind {
            ModelKind::Interaction if l != 1 => return spec("an Interaction Network has L = 1"),
            ModelKind::PartialObs => {
                let ld = self.decoder_steps as usize;
                if ld == 0 || ld > MAX_STEPS {
                    return spec("decoder steps must be 1..=11");
                }
                if self.history == 0 || self.history as usize > MAX_HISTORY {
                    return spec("roller history must be 1..=16");
                }
                if d.state == 0 {
                    return spec("partial observation needs a state");
                }
                if d.pos != 0 {
                    return spec("partial observation has no position layout (pos must be 0)");
                }
            }
            _ => {
                if d.pos == 0 || d.state as usize != 2 * d.pos as usize {
                    return spec("dynamics state must be [position (pos), velocity (pos)]");
                }
                if !self.dt.is_finite() || self.dt <= 0.0 {
                    return spec("dt must be positive");
                }
                if self.decoder_steps != 0 || self.history != 0 {
                    return spec("decoder steps and history are for partial observation only");
                }
            }
        }
        if self.mlps.len() != self.mlp_count() {
            return spec("wrong number of MLPs for the model kind");
        }
        if self.mlps.contains(&0) {
            return spec("an MLP has no layers");
        }
        let total: usize = self.mlps.iter().map(|&c| c as usize).sum();
        if total != self.layers.len() {
            return spec("MLP layer counts do not add up to the layer table");
        }
        let mut floats = 0usize;
        for l in &self.layers {
            let (i, o) = (l.n_in as usize, l.n_out as usize);
            if i == 0 || o == 0 || i > MAX_WIDTH || o > MAX_WIDTH {
                return spec("a layer width is 0 or above 4096");
            }
            floats += i * o + o;
        }
        for m in 0..self.mlps.len() {
            let (s, c) = self.mlp_range(m);
            let layers = self.layers.get(s..s + c).unwrap_or_default();
            for (k, pair) in (s + 1..).zip(layers.windows(2)) {
                let (prev, cur) = (pair[0], pair[1]);
                if prev.n_out != cur.n_in {
                    return Err(Error::BlobShape {
                        layer: k as u16,
                        expected: prev.n_out as u32,
                        found: cur.n_in as u32,
                    });
                }
            }
        }
        let dd = self.object_input();
        let ra = d.rel_attr as usize;
        let out = self.output_width();
        match self.kind {
            ModelKind::Interaction => {
                let (_, ee) = self.mlp_in_out(0);
                self.expect_in(0, 2 * dd + ra)?;
                self.expect_in(1, dd + ee)?;
                self.expect_out(1, out)?;
            }
            ModelKind::VanillaPropNet => {
                let (_, e) = self.mlp_in_out(1);
                for step in 0..l {
                    let (_, ee) = self.mlp_in_out(2 * step);
                    self.expect_in(2 * step, 2 * dd + ra + 2 * e)?;
                    self.expect_in(2 * step + 1, dd + ee + e)?;
                    self.expect_out(2 * step + 1, e)?;
                }
                self.expect_in(2 * l, e)?;
                self.expect_out(2 * l, out)?;
            }
            ModelKind::PropNet => self.check_propnet_module(0, ModuleIo { d: dd, ra, out })?,
            ModelKind::PartialObs => {
                let z = self.mlp_in_out(4).1;
                self.check_propnet_module(0, ModuleIo { d: dd, ra, out: z })?;
                self.check_propnet_module(5, ModuleIo { d: z, ra, out })?;
                let h = self.history as usize;
                self.expect_in(10, h * (z + d.action as usize))?;
                self.expect_out(10, z)?;
            }
        }
        Ok(floats)
    }
}

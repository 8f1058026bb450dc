//! Constructors of [`ModelSpec`] for each kind from a few widths: the architecture
//! vocabulary the training host and the tests share.

use super::spec::{Dims, LayerSpec, ModelKind, ModelSpec, Norm, Relations, MAX_LAYERS, MAX_MLPS};
use crate::error::{Error, Result};
use heapless::Vec;

/// Widths of a PropNet module (eq. 5). Every hidden layer has a ReLU; the predictor's last
/// layer does not.
#[derive(Debug, Clone, Copy)]
pub struct PropNetShape<'a> {
    /// Object encoder layer widths (last = `c_o` width).
    pub obj_enc: &'a [u16],
    /// Relation encoder layer widths (last = `c_r` width).
    pub rel_enc: &'a [u16],
    /// Effect width of the (single-layer) relation and object propagators.
    pub effect: u16,
    /// Predictor hidden widths (the output width comes from the kind).
    pub predictor: &'a [u16],
}

impl PropNetShape<'static> {
    /// The published PropNet architecture (cradle, rope, box encoder and decoder).
    pub const PUBLISHED: PropNetShape<'static> = PropNetShape {
        obj_enc: &[100, 100],
        rel_enc: &[150, 150, 150],
        effect: 100,
        predictor: &[100],
    };
}

/// Widths of a Vanilla PropNet step or an Interaction Network.
#[derive(Debug, Clone, Copy)]
pub struct VanillaShape<'a> {
    /// Relation MLP widths (ReLU everywhere; last = effect width).
    pub relation: &'a [u16],
    /// Object MLP widths (ReLU everywhere; last = object effect width). For an Interaction
    /// Network these are the hidden widths and the output layer is added.
    pub object: &'a [u16],
    /// Predictor hidden widths (Vanilla PropNet only).
    pub predictor: &'a [u16],
}

struct Builder {
    mlps: Vec<u8, MAX_MLPS>,
    layers: Vec<LayerSpec, MAX_LAYERS>,
}

fn width(x: usize) -> Result<u16> {
    u16::try_from(x).map_err(|_| Error::BlobSpec {
        what: "a layer width is 0 or above 4096",
    })
}

impl Builder {
    fn new() -> Self {
        Self {
            mlps: Vec::new(),
            layers: Vec::new(),
        }
    }

    /// An MLP from `n_in` through `widths`, ReLU on all layers but (if `!last_relu`) the last.
    fn mlp(&mut self, n_in: usize, widths: &[u16], last_relu: bool) -> Result<usize> {
        let full = Error::BlobSpec {
            what: "too many layers or MLPs",
        };
        let mut i = width(n_in)?;
        for (k, &o) in widths.iter().enumerate() {
            let relu = last_relu || k + 1 < widths.len();
            self.layers
                .push(LayerSpec {
                    n_in: i,
                    n_out: o,
                    relu,
                })
                .map_err(|_| full)?;
            i = o;
        }
        self.mlps.push(widths.len() as u8).map_err(|_| full)?;
        Ok(i as usize)
    }

    fn propnet_module(
        &mut self,
        d: usize,
        ra: usize,
        out: u16,
        s: &PropNetShape<'_>,
    ) -> Result<()> {
        let wco = self.mlp(d, s.obj_enc, true)?;
        let wcr = self.mlp(2 * d + ra, s.rel_enc, true)?;
        let e = s.effect as usize;
        self.mlp(wcr + 2 * e, &[s.effect], true)?;
        self.mlp(wco + e, &[s.effect], true)?;
        let mut pred: Vec<u16, 16> = Vec::new();
        pred.extend_from_slice(s.predictor)
            .map_err(|_| Error::BlobSpec {
                what: "too many layers or MLPs",
            })?;
        pred.push(out).map_err(|_| Error::BlobSpec {
            what: "too many layers or MLPs",
        })?;
        self.mlp(e, &pred, false)?;
        Ok(())
    }

    #[allow(clippy::too_many_arguments)]
    fn finish(
        self,
        kind: ModelKind,
        steps: u8,
        dec: u8,
        hist: u8,
        dims: Dims,
        dt: f32,
        norm: Norm,
    ) -> Result<ModelSpec> {
        let spec = ModelSpec {
            kind,
            steps,
            decoder_steps: dec,
            history: hist,
            dims,
            dt,
            norm,
            mlps: self.mlps,
            layers: self.layers,
            relations: Relations::Full,
        };
        spec.validate()?;
        Ok(spec)
    }
}

fn with_out<'v>(w: &[u16], out: u16, buf: &'v mut Vec<u16, 16>) -> Result<&'v [u16]> {
    let full = Error::BlobSpec {
        what: "too many layers or MLPs",
    };
    buf.extend_from_slice(w).map_err(|_| full)?;
    buf.push(out).map_err(|_| full)?;
    Ok(buf)
}

impl ModelSpec {
    /// The same spec with the relation layout of its training graphs set to `relations`
    /// (the constructors below record [`Relations::Full`]).
    pub fn with_relations(mut self, relations: Relations) -> Self {
        self.relations = relations;
        self
    }

    /// A PropNet dynamics model (eq. 5) with `steps` propagation steps.
    pub fn propnet(
        dims: Dims,
        norm: Norm,
        dt: f32,
        steps: u8,
        shape: &PropNetShape<'_>,
    ) -> Result<Self> {
        let mut b = Builder::new();
        let d = dims.attr as usize + dims.state as usize + dims.action as usize;
        b.propnet_module(d, dims.rel_attr as usize, dims.pos as u16, shape)?;
        b.finish(ModelKind::PropNet, steps, 0, 0, dims, dt, norm)
    }

    /// A Vanilla PropNet dynamics model (eq. 3) with `steps` steps of their own weights.
    pub fn vanilla(
        dims: Dims,
        norm: Norm,
        dt: f32,
        steps: u8,
        shape: &VanillaShape<'_>,
    ) -> Result<Self> {
        let mut b = Builder::new();
        let d = dims.attr as usize + dims.state as usize + dims.action as usize;
        let ra = dims.rel_attr as usize;
        let e = *shape.object.last().ok_or(Error::BlobSpec {
            what: "an MLP has no layers",
        })? as usize;
        for _ in 0..steps {
            let ee = b.mlp(2 * d + ra + 2 * e, shape.relation, true)?;
            b.mlp(d + ee + e, shape.object, true)?;
        }
        let mut buf = Vec::new();
        b.mlp(
            e,
            with_out(shape.predictor, dims.pos as u16, &mut buf)?,
            false,
        )?;
        b.finish(ModelKind::VanillaPropNet, steps, 0, 0, dims, dt, norm)
    }

    /// An Interaction Network: `shape.object` are the object MLP's hidden widths.
    pub fn interaction(dims: Dims, norm: Norm, dt: f32, shape: &VanillaShape<'_>) -> Result<Self> {
        let mut b = Builder::new();
        let d = dims.attr as usize + dims.state as usize + dims.action as usize;
        let ee = b.mlp(2 * d + dims.rel_attr as usize, shape.relation, true)?;
        let mut buf = Vec::new();
        b.mlp(
            d + ee,
            with_out(shape.object, dims.pos as u16, &mut buf)?,
            false,
        )?;
        b.finish(ModelKind::Interaction, 1, 0, 0, dims, dt, norm)
    }

    /// The partial-observation model: encoder module (`enc_steps`, output `latent`),
    /// decoder module (`dec_steps`), roller with `roller_hidden` widths over `history` steps.
    #[allow(clippy::too_many_arguments)]
    pub fn partial_obs(
        dims: Dims,
        norm: Norm,
        enc_steps: u8,
        dec_steps: u8,
        history: u8,
        latent: u16,
        enc: &PropNetShape<'_>,
        dec: &PropNetShape<'_>,
        roller_hidden: &[u16],
    ) -> Result<Self> {
        let mut b = Builder::new();
        let d = dims.attr as usize + dims.state as usize;
        let ra = dims.rel_attr as usize;
        b.propnet_module(d, ra, latent, enc)?;
        b.propnet_module(latent as usize, ra, dims.state as u16, dec)?;
        let mut buf = Vec::new();
        let n_in = history as usize * (latent as usize + dims.action as usize);
        b.mlp(n_in, with_out(roller_hidden, latent, &mut buf)?, false)?;
        b.finish(
            ModelKind::PartialObs,
            enc_steps,
            dec_steps,
            history,
            dims,
            0.0,
            norm,
        )
    }
}

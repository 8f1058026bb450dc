//! The models: a validated blob bound to its layers, and the forward passes of every kind.

pub mod engine;
pub mod grad;
mod partial;
mod propnet;
mod vanilla;

pub use engine::{Engine, Workspace};
pub use grad::GraphGrad;

use crate::blob::spec::{ModelSpec, MAX_LAYERS, MAX_MLPS};
use crate::blob::{parse, ModelKind, Relations};
use crate::error::{Error, Result};
use crate::nn::{Layers, Linear};
use crate::part::Part;
use heapless::Vec;

/// The arithmetic of the forward and backward passes an [`Engine`] ran ([`Engine::work`]),
/// what a target's cost model charges a tick for (the fault bench's Cortex-M4F clock).
/// Multiply-adds are counted as [`Model::multiply_adds`] counts them; outputs are the layer
/// outputs computed (rows times layer widths), each with its bias, activation and store.
/// A backward pass recomputes its forward pass, which counts as forward work.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Work {
    /// Multiply-adds of forward passes.
    pub forward_macs: u64,
    /// Layer outputs of forward passes.
    pub forward_outputs: u64,
    /// Multiply-adds of backward passes.
    pub backward_macs: u64,
    /// Layer outputs whose gradient backward passes computed.
    pub backward_outputs: u64,
}

impl Work {
    /// The work done since `earlier`, an earlier reading of the same counter.
    pub fn since(self, earlier: Work) -> Work {
        Work {
            forward_macs: self.forward_macs.wrapping_sub(earlier.forward_macs),
            forward_outputs: self.forward_outputs.wrapping_sub(earlier.forward_outputs),
            backward_macs: self.backward_macs.wrapping_sub(earlier.backward_macs),
            backward_outputs: self.backward_outputs.wrapping_sub(earlier.backward_outputs),
        }
    }

    /// Counts one forward pass of `cost` (multiply-adds, outputs).
    pub(crate) fn forward(&mut self, cost: (usize, usize)) {
        self.forward_macs = self.forward_macs.wrapping_add(cost.0 as u64);
        self.forward_outputs = self.forward_outputs.wrapping_add(cost.1 as u64);
    }

    /// Counts one backward pass of `cost` and the forward pass it recomputes.
    pub(crate) fn backward(&mut self, cost: (usize, usize)) {
        self.forward(cost);
        self.backward_macs = self.backward_macs.wrapping_add(cost.0 as u64);
        self.backward_outputs = self.backward_outputs.wrapping_add(cost.1 as u64);
    }
}

/// The passes an engine runs, for their [`Work`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Pass {
    /// One step of a dynamics model.
    Dynamics,
    /// The partial-observation encoder.
    Encoder,
    /// The partial-observation decoder.
    Decoder,
    /// The partial-observation roller (one row).
    Roller,
}

/// A model read from a blob: the spec and every layer, whose weights stay in the blob
/// bytes (flash on an MCU). Validated once, here; inference never re-checks the blob.
#[derive(Debug, Clone)]
pub struct Model<'a> {
    spec: ModelSpec,
    linears: Vec<Linear<'a>, MAX_LAYERS>,
    mlp_start: [usize; MAX_MLPS + 1],
}

impl<'a> Model<'a> {
    /// Validates `bytes` (see [`crate::blob::parse`]) and binds the layers in place.
    pub fn from_blob(bytes: &'a [u8]) -> Result<Self> {
        let parsed = parse(bytes)?;
        let spec = parsed.header.spec;
        let mut linears = Vec::new();
        let mut off = 0usize;
        for l in &spec.layers {
            let (i, o) = (l.n_in as usize, l.n_out as usize);
            let w = parsed.weights.part(off..off + i * o);
            let b = parsed.weights.part(off + i * o..off + i * o + o);
            off += i * o + o;
            // Cannot fail: validate() bounded the table at MAX_LAYERS.
            let _ = linears.push(Linear {
                w,
                b,
                n_in: i,
                n_out: o,
                relu: l.relu,
            });
        }
        let mut mlp_start = [0usize; MAX_MLPS + 1];
        let mut start = 0;
        for (slot, &c) in mlp_start.iter_mut().skip(1).zip(spec.mlps.iter()) {
            start += c as usize;
            *slot = start;
        }
        Ok(Self {
            spec,
            linears,
            mlp_start,
        })
    }

    /// The spec the blob carries.
    pub fn spec(&self) -> &ModelSpec {
        &self.spec
    }

    /// Checks that graphs of the `built` relation layout are the ones this model was
    /// trained on: `Ok` if they are, or if the blob does not record its layout
    /// ([`Relations::Unrecorded`], format version 1); [`Error::GraphRelations`] otherwise.
    /// Hosts call it once, when they decide which graphs to build.
    pub fn check_relations(&self, built: Relations) -> Result<()> {
        let trained = self.spec.relations;
        if trained == Relations::Unrecorded || trained == built {
            Ok(())
        } else {
            Err(Error::GraphRelations { trained, built })
        }
    }

    /// The model kind.
    pub fn kind(&self) -> ModelKind {
        self.spec.kind
    }

    /// The layers of MLP `m` (in the kind's order, see [`ModelKind`]).
    pub(crate) fn mlp(&self, m: usize) -> &[Linear<'a>] {
        match (self.mlp_start.get(m), self.mlp_start.get(m + 1)) {
            (Some(&a), Some(&b)) => self.linears.part(a..b),
            _ => &[],
        }
    }

    /// Multiply-adds of one forward step on a graph of `n` objects and `r` relations, as
    /// computed here (relation first layers factored per object).
    pub fn multiply_adds(&self, n: usize, r: usize) -> usize {
        match self.spec.kind {
            ModelKind::PropNet => propnet::multiply_adds(self, 0, self.spec.steps as usize, n, r),
            ModelKind::VanillaPropNet | ModelKind::Interaction => {
                vanilla::multiply_adds(self, n, r)
            }
            ModelKind::PartialObs => {
                propnet::multiply_adds(self, 0, self.spec.steps as usize, n, r)
                    + propnet::multiply_adds(self, 5, self.spec.decoder_steps as usize, n, r)
            }
        }
    }

    /// (multiply-adds, layer outputs) of one `pass` on a graph of `n` objects and `r`
    /// relations.
    pub(crate) fn cost(&self, pass: Pass, n: usize, r: usize) -> (usize, usize) {
        let steps = self.spec.steps as usize;
        match (pass, self.spec.kind) {
            (Pass::Dynamics, ModelKind::PropNet) => (
                propnet::multiply_adds(self, 0, steps, n, r),
                propnet::outputs(self, 0, steps, n, r),
            ),
            (Pass::Dynamics, ModelKind::VanillaPropNet | ModelKind::Interaction) => (
                vanilla::multiply_adds(self, n, r),
                vanilla::outputs(self, n, r),
            ),
            (Pass::Encoder, _) => (
                propnet::multiply_adds(self, partial::ENCODER, steps, n, r),
                propnet::outputs(self, partial::ENCODER, steps, n, r),
            ),
            (Pass::Decoder, _) => {
                let ds = self.spec.decoder_steps as usize;
                (
                    propnet::multiply_adds(self, partial::DECODER, ds, n, r),
                    propnet::outputs(self, partial::DECODER, ds, n, r),
                )
            }
            (Pass::Roller, _) => {
                let mlp = self.mlp(partial::ROLLER);
                (
                    mlp.iter().map(|l| l.n_in * l.n_out).sum(),
                    propnet::widths_sum(mlp),
                )
            }
            (Pass::Dynamics, ModelKind::PartialObs) => (0, 0),
        }
    }

    /// f32 slots of workspace arena this model needs for graphs of up to `n` objects and
    /// `r` relations.
    pub fn arena_floats(&self, n: usize, r: usize) -> usize {
        engine::plan(self, n, r).total
    }

    /// Bytes of workspace arena this model needs (see [`Model::arena_floats`]).
    pub fn arena_bytes(&self, n: usize, r: usize) -> usize {
        4 * self.arena_floats(n, r)
    }
}

/// Largest output width over the layers of MLPs `ms`.
pub(crate) fn max_out(model: &Model<'_>, ms: &[usize]) -> usize {
    ms.iter()
        .flat_map(|&m| model.mlp(m).iter())
        .map(|l| l.n_out)
        .max()
        .unwrap_or(0)
}

/// Carves `buf` into consecutive slices of the given lengths; `None` if it is too short.
pub(crate) fn carve<const K: usize>(buf: &mut [f32], sizes: [usize; K]) -> Option<[&mut [f32]; K]> {
    let total: usize = sizes.iter().sum();
    if total > buf.len() {
        return None;
    }
    let mut rest = buf;
    Some(sizes.map(|size| {
        let (a, b) = core::mem::take(&mut rest)
            .split_at_mut_checked(size)
            .unwrap_or_default();
        rest = b;
        a
    }))
}

/// Applies `layers` to the rows held in `p` (n rows), alternating between `p` and `q`.
/// If `defer_last_act`, the last layer's ReLU is not applied (the caller adds a residual
/// first). Returns `true` if the result is in `p`.
pub(crate) fn mlp_tail(
    p: &mut [f32],
    q: &mut [f32],
    layers: &[Linear<'_>],
    n: usize,
    defer_last_act: bool,
) -> bool {
    let mut in_p = true;
    let k = layers.len();
    for (i, l) in layers.iter().enumerate() {
        let mut l = *l;
        if defer_last_act && i + 1 == k {
            l.relu = false;
        }
        if in_p {
            crate::nn::linear_forward(q, p, l.n_in, &l, n);
        } else {
            crate::nn::linear_forward(p, q, l.n_in, &l, n);
        }
        in_p = !in_p;
    }
    in_p
}

/// The end of a relation MLP on one block of `mb` relations whose first-layer
/// pre-activations are in `ra` `(mb, first.n_out)`: the first layer's ReLU, the remaining
/// `layers`, then the effects `(mb, last width)` summed into their receivers' rows of `agg`
/// in relation order.
pub(crate) fn relation_tail_scatter(
    ra: &mut [f32],
    rb: &mut [f32],
    first: &Linear<'_>,
    layers: &[Linear<'_>],
    mb: usize,
    recv: &[u16],
    agg: &mut [f32],
) {
    let ee = layers.last().map_or(first.n_out, |l| l.n_out);
    if first.relu {
        crate::nn::relu_inplace(ra.part_mut(..mb * first.n_out));
    }
    let eff: &[f32] = if mlp_tail(ra, rb, layers, mb, false) {
        ra
    } else {
        rb
    };
    crate::nn::scatter_add(agg, eff, recv, ee);
}

/// A relation MLP whose first layer takes `[x_receiver, x_sender, attr]` (and, with `ph`,
/// `[h_receiver, h_sender]` after them), on relations `k0..k1`, from the per-object
/// projections `pe` (and `ph`) of that layer: every activation is kept in `acts`, and the
/// offset of the MLP's output there is returned. The sums run in the forward passes' order.
pub(crate) fn relation_mlp_save(
    acts: &mut [f32],
    mlp: &[Linear<'_>],
    pe: (&[f32], &[f32]),
    ph: Option<(&[f32], &[f32])>,
    g: &propnet::GraphIn<'_>,
    d: usize,
    (k0, k1): (usize, usize),
) -> usize {
    let mb = k1 - k0;
    let l0 = mlp.first_layer();
    let w1 = l0.n_out;
    let (recv, send) = (g.recv.part(k0..k1), g.send.part(k0..k1));
    crate::nn::fill_rows(acts, l0.b, mb); // (mb, w1)
    crate::nn::gather_add(acts, pe.0, recv, w1);
    crate::nn::gather_add(acts, pe.1, send, w1);
    let attrs = g.rel_attr.part(k0 * crate::graph::MAX_REL_ATTR..);
    let wa = l0.rows(2 * d, 2 * d + g.rad);
    crate::nn::matmul_acc(acts, attrs, crate::graph::MAX_REL_ATTR, wa, mb, g.rad, w1);
    if let Some((p3, p4)) = ph {
        crate::nn::gather_add(acts, p3, recv, w1);
        crate::nn::gather_add(acts, p4, send, w1);
    }
    crate::nn::mlp_finish_save(acts, mlp, mb, false);
    crate::nn::mlp_act_floats(mlp, mb) - mb * mlp.last_layer().n_out
}

/// Backward of the `[x_receiver, x_sender, attr]` part of a relation first layer `l0` on one
/// block: from `dpb` `(mb, l0.n_out)`, the gradient of its pre-activation, scatters into the
/// per-object projection gradients `dq` (receivers, senders) and adds the relation-attribute
/// gradient into `drel` (rows of stride `MAX_REL_ATTR`).
pub(crate) fn relation_input_backward(
    dpb: &[f32],
    l0: &Linear<'_>,
    g: &propnet::GraphIn<'_>,
    d: usize,
    (k0, k1): (usize, usize),
    dq: (&mut [f32], &mut [f32]),
    drel: &mut [f32],
) {
    let (mb, w1) = (k1 - k0, l0.n_out);
    crate::nn::scatter_add(dq.0, dpb, g.recv.part(k0..k1), w1);
    crate::nn::scatter_add(dq.1, dpb, g.send.part(k0..k1), w1);
    let wa = l0.rows(2 * d, 2 * d + g.rad);
    let dr = drel.part_mut(k0 * crate::graph::MAX_REL_ATTR..);
    crate::nn::matmul_t_acc(dr, crate::graph::MAX_REL_ATTR, dpb, wa, mb, g.rad, w1);
}

/// The end of [`relation_input_backward`] over all blocks: `dx(n, d) += dq.0 · W_recv^T +
/// dq.1 · W_send^T`, the gradient of the object inputs through the projections.
pub(crate) fn relation_input_finish(
    dx: &mut [f32],
    l0: &Linear<'_>,
    d: usize,
    n: usize,
    dq: (&[f32], &[f32]),
) {
    let w1 = l0.n_out;
    crate::nn::matmul_t_acc(dx, d, dq.0, l0.rows(0, d), n, d, w1);
    crate::nn::matmul_t_acc(dx, d, dq.1, l0.rows(d, 2 * d), n, d, w1);
}

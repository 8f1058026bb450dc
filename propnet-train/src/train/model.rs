//! The burn side of every model kind: one `Vec<Linear>` in the blob's layer-table order,
//! wired by the same [`ModelSpec`] the core reads, so export is a copy of the weights.
//! Relation layers on concatenated inputs are factored as in the core
//! (`W [a; b] = W_a a + W_b b`, per-object parts multiplied per object, then gathered);
//! object layers concatenate.

use crate::error::{HostError, Result};
use burn::module::{Module, Param, ParamId};
use burn::nn::Linear;
use burn::tensor::{activation::relu, Device, IndexingUpdateOp, Int, Tensor, TensorData};
use propnet_core::{ModelKind, ModelSpec};

/// A trainable parameter with a fixed id.
pub(crate) fn param<const D: usize>(id: u64, value: Tensor<D>) -> Param<Tensor<D>> {
    let mut p = Param::from_tensor(value);
    p.id = ParamId::from(id);
    p
}

/// The trainable parameters: every layer of the spec's table, in order.
#[derive(Module, Debug)]
pub struct Net {
    /// Dense layers; `weight` is `[in, out]` as in the blob.
    pub layers: Vec<Linear>,
}

impl Net {
    /// Fresh layers for `spec`, seeded (PyTorch's and burn's default distribution,
    /// U(-1/sqrt(in), 1/sqrt(in)) for weights and biases), so a run is reproducible.
    pub fn init(spec: &ModelSpec, seed: u64, device: &Device) -> Self {
        Self::from_weights(spec, &crate::synth::random_weights(spec, seed), device)
    }

    /// Layers from blob-ordered weights (`W (in, out)` then `b (out)` per layer). The
    /// parameter ids are fixed by position (layer `k`: weight `2k`, bias `2k + 1`), so Adam's
    /// state saved by one run finds its parameters again in a net rebuilt on `--resume`.
    pub fn from_weights(spec: &ModelSpec, weights: &[f32], device: &Device) -> Self {
        let mut off = 0;
        let layers = spec
            .layers
            .iter()
            .enumerate()
            .map(|(k, l)| {
                let (i, o) = (l.n_in as usize, l.n_out as usize);
                let w = Tensor::<2>::from_data(
                    TensorData::new(weights[off..off + i * o].to_vec(), [i, o]),
                    device,
                );
                let b = Tensor::<1>::from_data(
                    TensorData::new(weights[off + i * o..off + i * o + o].to_vec(), [o]),
                    device,
                );
                off += i * o + o;
                Linear {
                    weight: param(2 * k as u64, w),
                    bias: Some(param(2 * k as u64 + 1, b)),
                }
            })
            .collect();
        Self { layers }
    }

    /// The weights in blob order.
    pub fn weights(&self) -> Vec<f32> {
        let mut out = Vec::new();
        for l in &self.layers {
            out.extend(
                l.weight
                    .val()
                    .into_data()
                    .try_to_vec::<f32>()
                    .expect("f32 weights"),
            );
            match &l.bias {
                Some(b) => out.extend(b.val().into_data().try_to_vec::<f32>().expect("f32 bias")),
                None => out.extend(std::iter::repeat_n(0.0, l.weight.val().dims()[1])),
            }
        }
        out
    }
}

/// A batch of graphs, concatenated: object and relation rows of every graph, relation
/// indices offset into the stacked objects.
#[derive(Debug, Clone)]
pub struct Batch {
    /// Normalised object inputs `(objects, D)`.
    pub x: Tensor<2>,
    /// Relation attributes `(relations, RA)`.
    pub rel_attr: Tensor<2>,
    /// Receivers `(relations)`.
    pub recv: Tensor<1, Int>,
    /// Senders `(relations)`.
    pub send: Tensor<1, Int>,
    /// Objects in all.
    pub n: usize,
}

fn mlp(net: &Net, spec: &ModelSpec, m: usize, x: Tensor<2>, defer_last_act: bool) -> Tensor<2> {
    let (s, _) = spec.mlp_range(m);
    let first = net.layers[s].forward(x);
    mlp_tail(net, spec, m, first, defer_last_act)
}

/// MLP `m` of the spec on `x` (its ReLUs as the spec says).
pub fn mlp_forward(net: &Net, spec: &ModelSpec, m: usize, x: Tensor<2>) -> Tensor<2> {
    mlp(net, spec, m, x, false)
}

/// The rest of MLP `m` after its first layer's affine output `x` (its ReLU included).
fn mlp_tail(
    net: &Net,
    spec: &ModelSpec,
    m: usize,
    mut x: Tensor<2>,
    defer_last_act: bool,
) -> Tensor<2> {
    let (s, c) = spec.mlp_range(m);
    for k in s..s + c {
        if k > s {
            x = net.layers[k].forward(x);
        }
        if spec.layers[k].relu && !(defer_last_act && k + 1 == s + c) {
            x = relu(x);
        }
    }
    x
}

/// One input part of a relation MLP's first layer: a per-relation tensor, or a per-object
/// tensor gathered by relation index (receivers or senders).
enum Part<'a> {
    /// `(relations, w)`.
    Rel(Tensor<2>),
    /// `(objects, w)`, gathered by the index.
    Obj(Tensor<2>, &'a Tensor<1, Int>),
}

/// `W[row0..] [a; b; ...]` (+ the bias if `bias`) for a layer on the concatenation of
/// `parts` starting at input row `row0`, factored exactly as the core does:
/// `W [a; b] = W_a a + W_b b`, with per-object parts multiplied per object and then
/// gathered, so a relation costs only its own part. `(relations, out)`, before the
/// activation.
fn factored(layer: &Linear, row0: usize, parts: Vec<Part<'_>>, bias: bool) -> Tensor<2> {
    let w = layer.weight.val(); // (in, out)
    let out = w.dims()[1];
    let mut row = row0;
    let mut acc: Option<Tensor<2>> = None;
    for p in parts {
        let (t, idx) = match p {
            Part::Rel(t) => (t, None),
            Part::Obj(t, i) => (t, Some(i)),
        };
        let k = t.dims()[1];
        let y = t.matmul(w.clone().slice([row..row + k, 0..out]));
        row += k;
        let y = match idx {
            Some(i) => y.select(0, i.clone()),
            None => y,
        };
        acc = Some(match acc {
            Some(a) => a + y,
            None => y,
        });
    }
    let acc = acc.expect("a relation layer has inputs");
    match (&layer.bias, bias) {
        (Some(b), true) => acc + b.val().unsqueeze_dim(0),
        _ => acc,
    }
}

fn last_relu(spec: &ModelSpec, m: usize) -> bool {
    let (s, c) = spec.mlp_range(m);
    spec.layers[s + c - 1].relu
}

fn out_width(spec: &ModelSpec, m: usize) -> usize {
    let (s, c) = spec.mlp_range(m);
    spec.layers[s + c - 1].n_out as usize
}

fn scatter(e: Tensor<2>, recv: &Tensor<1, Int>, n: usize) -> Tensor<2> {
    let w = e.dims()[1];
    Tensor::<2>::zeros([n, w], &e.device()).select_assign(0, recv.clone(), e, IndexingUpdateOp::Add)
}

/// The PropNet module at MLP `m` (eq. 5), `steps` propagation steps.
pub fn propnet_module(
    net: &Net,
    spec: &ModelSpec,
    m: usize,
    steps: usize,
    x: Tensor<2>,
    b: &Batch,
) -> Tensor<2> {
    let c_o = mlp(net, spec, m, x.clone(), false);
    let (rs, _) = spec.mlp_range(m + 1);
    let rel_first = factored(
        &net.layers[rs],
        0,
        vec![
            Part::Obj(x.clone(), &b.recv),
            Part::Obj(x, &b.send),
            Part::Rel(b.rel_attr.clone()),
        ],
        true,
    );
    let c_r = mlp_tail(net, spec, m + 1, rel_first, false);
    let e = out_width(spec, m + 3);
    let mut h = Tensor::<2>::zeros([b.n, e], &c_o.device());
    let act = last_relu(spec, m + 3);
    // W_c c_r + bias is the same at every propagation step: computed once.
    let (ps, _) = spec.mlp_range(m + 2);
    let c_w = c_r.dims()[1];
    let prop = &net.layers[ps];
    let c_term = factored(prop, 0, vec![Part::Rel(c_r)], true);
    for _ in 0..steps {
        let eff_first = c_term.clone()
            + factored(
                prop,
                c_w,
                vec![Part::Obj(h.clone(), &b.recv), Part::Obj(h.clone(), &b.send)],
                false,
            );
        let eff = mlp_tail(net, spec, m + 2, eff_first, false);
        let agg = scatter(eff, &b.recv, b.n);
        let y = mlp(
            net,
            spec,
            m + 3,
            Tensor::cat(vec![c_o.clone(), agg], 1),
            true,
        ) + h;
        h = if act { relu(y) } else { y };
    }
    mlp(net, spec, m + 4, h, false)
}

/// Vanilla PropNet (eq. 3) or, for [`ModelKind::Interaction`], the Interaction Network.
pub fn vanilla(net: &Net, spec: &ModelSpec, b: &Batch) -> Tensor<2> {
    let steps = spec.steps as usize;
    let is_in = spec.kind == ModelKind::Interaction;
    let e = out_width(spec, 1);
    let mut h = Tensor::<2>::zeros([b.n, e], &b.x.device());
    for l in 0..steps {
        let mut parts = vec![
            Part::Obj(b.x.clone(), &b.recv),
            Part::Obj(b.x.clone(), &b.send),
            Part::Rel(b.rel_attr.clone()),
        ];
        if !is_in {
            parts.push(Part::Obj(h.clone(), &b.recv));
            parts.push(Part::Obj(h.clone(), &b.send));
        }
        let (rs, _) = spec.mlp_range(2 * l);
        let first = factored(&net.layers[rs], 0, parts, true);
        let eff = mlp_tail(net, spec, 2 * l, first, false);
        let agg = scatter(eff, &b.recv, b.n);
        let mut parts = vec![b.x.clone(), agg];
        if !is_in {
            parts.push(h.clone());
        }
        let out = mlp(net, spec, 2 * l + 1, Tensor::cat(parts, 1), false);
        if is_in {
            return out;
        }
        h = out;
    }
    mlp(net, spec, 2 * steps, h, false)
}

/// One forward pass of a dynamics model: normalised next velocities `(objects, pos)`.
pub fn forward(net: &Net, spec: &ModelSpec, b: &Batch) -> Result<Tensor<2>> {
    match spec.kind {
        ModelKind::PropNet => Ok(propnet_module(
            net,
            spec,
            0,
            spec.steps as usize,
            b.x.clone(),
            b,
        )),
        ModelKind::VanillaPropNet | ModelKind::Interaction => Ok(vanilla(net, spec, b)),
        _ => Err(HostError::Input(
            "the partial-observation model is trained with encode/decode/roll".into(),
        )),
    }
}

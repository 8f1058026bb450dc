//! Vector-Jacobian products of the engine's calls: the gradient of a scalar loss with
//! respect to a graph's inputs (states, actions, object and relation attributes), in raw
//! units, given its gradient with respect to a call's output.
//!
//! Every call recomputes its forward pass in the workspace (nothing is kept between
//! calls), so a rollout's backward pass needs only the per-step states, never per-step
//! activations. Gradients are *added* into [`GraphGrad`]; [`GraphGrad::clear`] zeroes it.

use super::engine::Engine;
use super::propnet::{self, GraphIn};
use super::{carve, partial, vanilla, Model, Pass};
use crate::blob::{ModelKind, Stat};
use crate::error::{Error, Result};
use crate::graph::{Graph, MAX_ACTION, MAX_ATTR, MAX_REL_ATTR, MAX_STATE};
use crate::nn::{mlp_act_floats, mlp_backward, mlp_forward_save};
use crate::part::{copy, Part};

/// Gradients with respect to every input of a [`Graph<N, R>`], in the graph's raw units.
#[derive(Clone, Debug)]
pub struct GraphGrad<const N: usize, const R: usize> {
    /// `d loss / d attr`, per object.
    pub attr: [[f32; MAX_ATTR]; N],
    /// `d loss / d state`, per object.
    pub state: [[f32; MAX_STATE]; N],
    /// `d loss / d action`, per object.
    pub action: [[f32; MAX_ACTION]; N],
    /// `d loss / d relation attr`, per relation.
    pub rel_attr: [[f32; MAX_REL_ATTR]; R],
}

impl<const N: usize, const R: usize> GraphGrad<N, R> {
    /// All zeros (usable in a `static`).
    pub const fn new() -> Self {
        Self {
            attr: [[0.0; MAX_ATTR]; N],
            state: [[0.0; MAX_STATE]; N],
            action: [[0.0; MAX_ACTION]; N],
            rel_attr: [[0.0; MAX_REL_ATTR]; R],
        }
    }

    /// Zeroes every gradient.
    pub fn clear(&mut self) {
        *self = Self::new();
    }
}

impl<const N: usize, const R: usize> Default for GraphGrad<N, R> {
    fn default() -> Self {
        Self::new()
    }
}

/// Arena regions of a gradient call: object inputs, their gradient, relation-attribute
/// gradient, output gradient, module arena.
const GRAD_REGIONS: usize = 5;

/// Region sizes of a gradient call of `model` on `n` objects, `r` relations.
pub(crate) fn grad_plan(model: &Model<'_>, n: usize, r: usize) -> [usize; GRAD_REGIONS] {
    let s = model.spec();
    let d = s.object_input();
    let module = match s.kind {
        ModelKind::PropNet => propnet::grad_floats(model, 0, s.steps as usize, n, r),
        ModelKind::VanillaPropNet | ModelKind::Interaction => vanilla::grad_floats(model, n, r),
        ModelKind::PartialObs => {
            propnet::grad_floats(model, partial::ENCODER, s.steps as usize, n, r)
                .max(roller_floats(model))
        }
    };
    let out = match s.kind {
        ModelKind::PartialObs => s.latent_width(),
        _ => s.output_width(),
    };
    [n * d, n * d, r * MAX_REL_ATTR, n * out, module]
}

/// Floats of the roller's backward: input, activations, three scratch rows, input gradient.
fn roller_floats(model: &Model<'_>) -> usize {
    let mlp = model.mlp(partial::ROLLER);
    let maxw = mlp.iter().map(|l| l.n_out).max().unwrap_or(0);
    let n_in = mlp.first().map_or(0, |l| l.n_in);
    2 * n_in + mlp_act_floats(mlp, 1) + 3 * maxw
}

impl Model<'_> {
    /// f32 slots of workspace arena the gradient calls ([`Engine::predict_vjp`],
    /// [`Engine::step_vjp`], [`Engine::encode_vjp`], [`Engine::roll_vjp`]) need for graphs
    /// of up to `n` objects and `r` relations (at least [`Model::arena_floats`]).
    pub fn grad_arena_floats(&self, n: usize, r: usize) -> usize {
        let g: usize = grad_plan(self, n, r).iter().sum();
        g.max(self.arena_floats(n, r))
    }

    /// f32 slots of workspace arena [`Engine::roll_vjp`] needs on its own (latent planning
    /// needs no encoder gradient): the roller's input, activations and scratch. 0 for a
    /// model without a roller.
    pub fn roll_grad_floats(&self) -> usize {
        if self.kind() == ModelKind::PartialObs {
            roller_floats(self)
        } else {
            0
        }
    }
}

/// Adds `dx / std` of one normalised input row into the raw-unit gradient rows.
fn unnormalise_row(
    dx: &[f32],
    norm: (&[Stat], &[Stat], &[Stat]),
    rows: (&mut [f32], &mut [f32], &mut [f32]),
) {
    let mut dx = dx.iter();
    for (stats, dst) in [(norm.0, rows.0), (norm.1, rows.1), (norm.2, rows.2)] {
        for (g, s) in dst.iter_mut().zip(stats) {
            if let Some(v) = dx.next() {
                *g += v / s.std;
            }
        }
    }
}

impl<const N: usize, const R: usize, const F: usize> Engine<'_, '_, N, R, F> {
    /// The workspace check of the gradient calls.
    fn grad_regions(&self, n: usize, r: usize) -> Result<[usize; GRAD_REGIONS]> {
        self.check_grad_fits()?;
        Ok(grad_plan(self.model(), n, r))
    }

    /// Gradient of [`Engine::predict`]: given `dout` `(n_objects, pos)`, the gradient of a
    /// loss with respect to the normalised output, adds the loss's gradient with respect to
    /// every input of `g` into `grad`. Needs [`Model::grad_arena_floats`] of workspace.
    pub fn predict_vjp(
        &mut self,
        g: &Graph<N, R>,
        dout: &[f32],
        grad: &mut GraphGrad<N, R>,
    ) -> Result<()> {
        let pos = self.model().spec().output_width();
        let n = g.n_objects();
        if dout.len() != n * pos {
            return Err(Error::CallShape {
                what: "dout",
                expected: n * pos,
                found: dout.len(),
            });
        }
        if let Some(i) = dout.iter().position(|v| !v.is_finite()) {
            return Err(Error::InputNotFinite {
                index: i / pos.max(1),
            });
        }
        self.dynamics_vjp(g, |d| d.copy_from_slice(dout), grad)
    }

    /// Gradient of [`Engine::step`]: given `dnext` `(n_objects)` rows, the gradient of a
    /// loss with respect to the next raw states, adds the gradient with respect to every
    /// input of `g` (the current states, actions and attributes) into `grad`.
    pub fn step_vjp(
        &mut self,
        g: &Graph<N, R>,
        dnext: &[[f32; MAX_STATE]],
        grad: &mut GraphGrad<N, R>,
    ) -> Result<()> {
        let n = g.n_objects();
        if dnext.len() != n {
            return Err(Error::CallShape {
                what: "dnext",
                expected: n,
                found: dnext.len(),
            });
        }
        if let Some(i) = dnext.iter().position(|r| r.iter().any(|v| !v.is_finite())) {
            return Err(Error::InputNotFinite { index: i });
        }
        let spec = self.model().spec();
        let pos = spec.dims.pos as usize;
        let dt = spec.dt;
        let vstd = spec.velocity_stats().map(|s| s.std);
        // v' = out * std_v + mean_v, p' = p + v' dt:
        // d out = (d v' + d p' dt) std_v and d p += d p'.
        let fill = |d: &mut [f32]| {
            for (drow, row) in d.chunks_exact_mut(pos.max(1)).zip(dnext) {
                let (p, v) = row.split_at(pos.min(row.len()));
                for (((dk, pk), vk), sk) in drow.iter_mut().zip(p).zip(v).zip(&vstd) {
                    *dk = (vk + pk * dt) * sk;
                }
            }
        };
        self.dynamics_vjp(g, fill, grad)?;
        for (gs, row) in grad.state.iter_mut().zip(dnext) {
            for (a, b) in gs.iter_mut().zip(row).take(pos) {
                *a += b;
            }
        }
        Ok(())
    }

    /// The backward pass of a dynamics model, its output gradient written by `fill`.
    fn dynamics_vjp(
        &mut self,
        g: &Graph<N, R>,
        fill: impl FnOnce(&mut [f32]),
        grad: &mut GraphGrad<N, R>,
    ) -> Result<()> {
        let kind = self.model().kind();
        if kind == ModelKind::PartialObs {
            return Err(Error::CallWrongKind);
        }
        self.module_vjp(
            Pass::Dynamics,
            g,
            fill,
            grad,
            |model, gi, module, dbuf, dx, drel| match kind {
                ModelKind::PropNet => {
                    let steps = model.spec().steps as usize;
                    propnet::backward(model, 0, steps, gi, module, dbuf, dx, drel)
                }
                _ => vanilla::backward(model, gi, module, dbuf, dx, drel),
            },
        )
    }

    /// Loads `g`'s inputs, writes the output gradient with `fill`, runs `backward`
    /// (model, graph inputs, module arena, output gradient, input and relation-attribute
    /// gradients) and adds the result into `grad` in raw units.
    fn module_vjp(
        &mut self,
        pass: Pass,
        g: &Graph<N, R>,
        fill: impl FnOnce(&mut [f32]),
        grad: &mut GraphGrad<N, R>,
        backward: impl FnOnce(&Model<'_>, &GraphIn<'_>, &mut [f32], &[f32], &mut [f32], &mut [f32]),
    ) -> Result<()> {
        let (n, r) = (g.n_objects(), g.n_relations());
        let sizes = self.grad_regions(n, r)?;
        self.load_inputs(g)?;
        let (model, arena) = self.parts();
        let Some([x, dx, drel, dbuf, module]) = carve(arena, sizes) else {
            return Err(Error::WorkspaceTooSmall {
                need_bytes: 4 * sizes.iter().sum::<usize>(),
                have_bytes: 4 * F,
            });
        };
        dx.fill(0.0);
        drel.fill(0.0);
        fill(dbuf);
        let gi = GraphIn {
            n,
            x,
            rel_attr: g.rel_attr_rows(),
            rad: model.spec().dims.rel_attr as usize,
            recv: g.receivers(),
            send: g.senders(),
        };
        backward(model, &gi, module, dbuf, dx, drel);
        add_input_grads(model, n, dx, drel, r, grad);
        self.charge_backward(pass, n, r);
        Ok(())
    }

    /// Gradient of [`Engine::encode`]'s latent: given `dlatent` `(latent)`, adds the
    /// gradient with respect to the visible objects' raw states and the relation
    /// attributes into `grad`.
    pub fn encode_vjp(
        &mut self,
        g: &Graph<N, R>,
        dlatent: &[f32],
        grad: &mut GraphGrad<N, R>,
    ) -> Result<()> {
        if self.model().kind() != ModelKind::PartialObs {
            return Err(Error::CallWrongKind);
        }
        let z = self.model().spec().latent_width();
        if dlatent.len() != z {
            return Err(Error::CallShape {
                what: "dlatent",
                expected: z,
                found: dlatent.len(),
            });
        }
        if let Some(i) = dlatent.iter().position(|v| !v.is_finite()) {
            return Err(Error::InputNotFinite { index: i });
        }
        // latent = sum of the per-object encodings: each row's gradient is dlatent.
        let fill = |dbuf: &mut [f32]| {
            for row in dbuf.chunks_exact_mut(z.max(1)) {
                row.copy_from_slice(dlatent);
            }
        };
        self.module_vjp(
            Pass::Encoder,
            g,
            fill,
            grad,
            |model, gi, module, dbuf, dx, drel| {
                let steps = model.spec().steps as usize;
                propnet::backward(model, partial::ENCODER, steps, gi, module, dbuf, dx, drel)
            },
        )
    }

    /// Gradient of [`Engine::roll`]: given `dout` `(latent)`, adds the gradient with respect
    /// to the latents `(history, latent)` into `dlatents` and to the raw actions
    /// `(history, action)` into `dactions`. Needs [`Model::roll_grad_floats`] of workspace.
    pub fn roll_vjp(
        &mut self,
        latents: &[f32],
        actions: &[f32],
        dout: &[f32],
        dlatents: &mut [f32],
        dactions: &mut [f32],
    ) -> Result<()> {
        if self.model().kind() != ModelKind::PartialObs {
            return Err(Error::CallWrongKind);
        }
        let spec = self.model().spec();
        let (h, z, a) = (
            spec.history as usize,
            spec.latent_width(),
            spec.dims.action as usize,
        );
        for (what, len, want) in [
            ("latents", latents.len(), h * z),
            ("actions", actions.len(), h * a),
            ("dout", dout.len(), z),
            ("dlatents", dlatents.len(), h * z),
            ("dactions", dactions.len(), h * a),
        ] {
            if len != want {
                return Err(Error::CallShape {
                    what,
                    expected: want,
                    found: len,
                });
            }
        }
        for v in [latents, actions, dout] {
            if let Some(i) = v.iter().position(|x| !x.is_finite()) {
                return Err(Error::InputNotFinite { index: i });
            }
        }
        // Only the roller's rows are needed (not the encoder's gradient arena).
        let (model, arena) = self.parts();
        let mlp = model.mlp(partial::ROLLER);
        let n_in = h * (z + a);
        let maxw = mlp.iter().map(|l| l.n_out).max().unwrap_or(0);
        let sizes = [n_in, n_in, mlp_act_floats(mlp, 1), maxw, maxw, maxw];
        let Some([input, dinput, acts, dpre, ga, gb]) = carve(arena, sizes) else {
            return Err(Error::WorkspaceTooSmall {
                need_bytes: 4 * sizes.iter().sum::<usize>(),
                have_bytes: 4 * F,
            });
        };
        let norm = &model.spec().norm.action;
        copy(input.part_mut(..h * z), latents);
        for (dst, src) in input
            .part_mut(h * z..)
            .chunks_exact_mut(a.max(1))
            .zip(actions.chunks_exact(a.max(1)))
        {
            for ((d, v), s) in dst.iter_mut().zip(src).zip(norm) {
                *d = (*v - s.mean) / s.std;
            }
        }
        mlp_forward_save(acts, input, n_in, mlp, 1);
        dinput.fill(0.0);
        mlp_backward(dinput, n_in, dout, acts, mlp, 1, dpre, ga, gb);
        for (d, g) in dlatents.iter_mut().zip(dinput.part(..h * z)) {
            *d += *g;
        }
        for (drow, grow) in dactions
            .chunks_exact_mut(a.max(1))
            .zip(dinput.part(h * z..).chunks_exact(a.max(1)))
        {
            for ((d, g), s) in drow.iter_mut().zip(grow).zip(norm) {
                *d += *g / s.std;
            }
        }
        self.charge_backward(Pass::Roller, 0, 0);
        Ok(())
    }
}

/// Adds the normalised-input gradients `dx (n, d)` and `drel (r, MAX_REL_ATTR)` into `grad`
/// in raw units.
fn add_input_grads<const N: usize, const R: usize>(
    model: &Model<'_>,
    n: usize,
    dx: &[f32],
    drel: &[f32],
    r: usize,
    grad: &mut GraphGrad<N, R>,
) {
    let spec = model.spec();
    let d = spec.object_input();
    let dims = spec.dims;
    let (na, ns) = (dims.attr as usize, dims.state as usize);
    let nact = if spec.kind == ModelKind::PartialObs {
        0
    } else {
        dims.action as usize
    };
    let norm = &spec.norm;
    let rows = grad
        .attr
        .iter_mut()
        .zip(grad.state.iter_mut())
        .zip(grad.action.iter_mut());
    for (i, ((ga, gs), gact)) in rows.enumerate().take(n) {
        unnormalise_row(
            dx.part(i * d..(i + 1) * d),
            (
                &norm.attr,
                &norm.state,
                norm.action.part(..nact.min(norm.action.len())),
            ),
            (ga.part_mut(..na), gs.part_mut(..ns), gact.part_mut(..nact)),
        );
    }
    let rad = dims.rel_attr as usize;
    for (row, gr) in drel
        .chunks_exact(MAX_REL_ATTR)
        .take(r)
        .zip(grad.rel_attr.iter_mut())
    {
        for (g, v) in gr.part_mut(..rad).iter_mut().zip(row) {
            *g += *v;
        }
    }
}

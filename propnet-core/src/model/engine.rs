//! The engine: a model bound to a statically sized workspace, and the calls of inference.

use super::propnet::{self, GraphIn};
use super::{carve, max_out, partial, vanilla, Model, Pass, Work};
use crate::blob::ModelKind;
use crate::error::{Error, Result};
use crate::graph::{Graph, MAX_ACTION, MAX_ATTR, MAX_REL_ATTR, MAX_STATE};
use crate::part::{copy, Part};

/// The activation memory of inference: an arena of `F` f32, for graphs of at most `N`
/// objects and `R` relations. Its size is fixed at compile time and it can be a `static`:
///
/// ```
/// use propnet_core::Workspace;
/// static mut WS: Workspace<10, 18, 16_000> = Workspace::new();
/// assert_eq!(Workspace::<10, 18, 16_000>::BYTES, 64_000);
/// ```
///
/// How many floats a model needs is [`Model::arena_floats`]`(N, R)`; binding a model to a
/// workspace that is too small is refused with both numbers.
#[repr(C, align(64))]
pub struct Workspace<const N: usize, const R: usize, const F: usize> {
    arena: [f32; F],
}

impl<const N: usize, const R: usize, const F: usize> Workspace<N, R, F> {
    /// Size of the workspace in bytes.
    pub const BYTES: usize = core::mem::size_of::<Self>();

    /// A zeroed workspace (usable in a `static`).
    pub const fn new() -> Self {
        Self { arena: [0.0; F] }
    }
}

impl<const N: usize, const R: usize, const F: usize> Default for Workspace<N, R, F> {
    fn default() -> Self {
        Self::new()
    }
}

/// Arena regions, in order: object inputs, module scratch, output, then (partial
/// observation) encodings, decodings, latent, roller input, roller scratch a/b, roller output.
const REGIONS: usize = 10;

/// How a model lays out its arena at given capacities.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Plan {
    /// Region sizes in floats.
    pub sizes: [usize; REGIONS],
    /// Their sum.
    pub total: usize,
}

/// The arena layout of `model` for `n` objects and `r` relations.
pub(crate) fn plan(model: &Model<'_>, n: usize, r: usize) -> Plan {
    let s = model.spec();
    let d = s.object_input();
    let out = s.output_width();
    let sizes = match s.kind {
        ModelKind::PropNet => [
            n * d,
            propnet::arena_floats(model, 0, n, r),
            n * out,
            0,
            0,
            0,
            0,
            0,
            0,
            0,
        ],
        ModelKind::VanillaPropNet | ModelKind::Interaction => [
            n * d,
            vanilla::arena_floats(model, n, r),
            n * out,
            0,
            0,
            0,
            0,
            0,
            0,
            0,
        ],
        ModelKind::PartialObs => {
            let z = s.latent_width();
            let h = s.history as usize;
            let roll = max_out(model, &[partial::ROLLER]);
            [
                n * d,
                partial::module_floats(model, n, r),
                0,
                n * z,
                n * out,
                z,
                h * (z + s.dims.action as usize),
                roll,
                roll,
                z,
            ]
        }
    };
    Plan {
        sizes,
        total: sizes.iter().sum(),
    }
}

/// The result of [`Engine::encode`].
#[derive(Debug)]
pub struct Encoding<'e> {
    /// Per-object encoder outputs, `(n_objects, latent)`.
    pub per_object: &'e [f32],
    /// Their sum, `(latent)`.
    pub latent: &'e [f32],
}

/// The result of [`Engine::decode`].
#[derive(Debug)]
pub struct Decoding<'e> {
    /// Per-object encoder outputs, `(n_objects, latent)`.
    pub per_object: &'e [f32],
    /// Their sum, `(latent)`.
    pub latent: &'e [f32],
    /// Decoded normalised states, `(n_objects, state)`.
    pub decoded: &'e [f32],
}

/// A model bound to a workspace: every call runs in the workspace's memory and allocates
/// nothing. Capacities `N`, `R` are those of the graphs it accepts.
pub struct Engine<'b, 'w, const N: usize, const R: usize, const F: usize> {
    model: Model<'b>,
    ws: &'w mut Workspace<N, R, F>,
    plan: Plan,
    /// Floats the gradient calls need at capacity (`Model::grad_arena_floats(N, R)`).
    grad_need: usize,
    /// The passes run since binding.
    work: Work,
}

impl<'b, 'w, const N: usize, const R: usize, const F: usize> Engine<'b, 'w, N, R, F> {
    /// Binds `model` to `ws`; refused with the numbers if the model does not fit at capacity.
    pub fn new(model: Model<'b>, ws: &'w mut Workspace<N, R, F>) -> Result<Self> {
        let plan = plan(&model, N, R);
        if plan.total > F {
            return Err(Error::WorkspaceTooSmall {
                need_bytes: 4 * plan.total,
                have_bytes: 4 * F,
            });
        }
        let grad_need = model.grad_arena_floats(N, R);
        Ok(Self {
            model,
            ws,
            plan,
            grad_need,
            work: Work::default(),
        })
    }

    /// The bound model.
    pub fn model(&self) -> &Model<'b> {
        &self.model
    }

    /// The arithmetic of every pass run since binding (forward and backward multiply-adds
    /// and layer outputs); [`Work::since`] gives one call's or one tick's.
    pub fn work(&self) -> Work {
        self.work
    }

    /// Counts a backward pass (and its recomputed forward) of `pass` on `n`, `r`.
    pub(super) fn charge_backward(&mut self, pass: Pass, n: usize, r: usize) {
        let cost = self.model.cost(pass, n, r);
        self.work.backward(cost);
    }

    /// Refuses the gradient calls, with the numbers, if they do not fit the workspace.
    pub(super) fn check_grad_fits(&self) -> Result<()> {
        if self.grad_need > F {
            return Err(Error::WorkspaceTooSmall {
                need_bytes: 4 * self.grad_need,
                have_bytes: 4 * F,
            });
        }
        Ok(())
    }

    /// The model and the whole arena, borrowed apart.
    pub(super) fn parts(&mut self) -> (&Model<'b>, &mut [f32]) {
        (&self.model, &mut self.ws.arena)
    }

    fn check_dims(&self, g: &Graph<N, R>) -> Result<()> {
        let d = self.model.spec().graph_dims();
        let gd = g.dims();
        let pairs = [
            ("attr", d.attr, gd.attr),
            ("state", d.state, gd.state),
            ("action", d.action, gd.action),
            ("relation attr", d.rel_attr, gd.rel_attr),
        ];
        for (what, expected, found) in pairs {
            if expected != found {
                return Err(Error::GraphDims {
                    what,
                    expected,
                    found,
                });
            }
        }
        Ok(())
    }

    /// Normalises the graph's raw inputs into region 0; refuses non-finite inputs.
    pub(super) fn load_inputs(&mut self, g: &Graph<N, R>) -> Result<()> {
        self.check_dims(g)?;
        let spec = self.model.spec();
        let norm = &spec.norm;
        let with_action = spec.kind != ModelKind::PartialObs;
        let d = spec.object_input();
        let x = self.ws.arena.part_mut(..g.n_objects() * d);
        let rows = g
            .attr_rows()
            .iter()
            .zip(g.state_rows())
            .zip(g.action_rows());
        for (i, (row, ((attr, state), action))) in
            x.chunks_exact_mut(d.max(1)).zip(rows).enumerate()
        {
            let mut bad = false;
            let mut c = 0;
            let mut put = |v: f32, s: &crate::blob::Stat| {
                bad |= !v.is_finite();
                if let Some(x) = row.get_mut(c) {
                    *x = (v - s.mean) / s.std;
                }
                c += 1;
            };
            for (v, s) in attr.part(..MAX_ATTR).iter().zip(&norm.attr) {
                put(*v, s);
            }
            for (v, s) in state.part(..MAX_STATE).iter().zip(&norm.state) {
                put(*v, s);
            }
            if with_action {
                for (v, s) in action.part(..MAX_ACTION).iter().zip(&norm.action) {
                    put(*v, s);
                }
            }
            if bad {
                return Err(Error::InputNotFinite { index: i });
            }
        }
        let rad = spec.dims.rel_attr as usize;
        for (k, row) in g.rel_attr_rows().chunks_exact(MAX_REL_ATTR).enumerate() {
            if row.part(..rad).iter().any(|v| !v.is_finite()) {
                return Err(Error::InputRelationNotFinite { index: k });
            }
        }
        Ok(())
    }

    /// The error for an arena that cannot be carved (never happens after `new`).
    fn too_small(&self) -> Error {
        Error::WorkspaceTooSmall {
            need_bytes: 4 * self.plan.total,
            have_bytes: 4 * F,
        }
    }

    /// One forward pass of a dynamics model: the normalised next velocity of every object,
    /// `(n_objects, pos)`, as the network outputs it. Errors on a partial-observation model,
    /// a graph of other dimensions, or non-finite inputs.
    pub fn predict(&mut self, g: &Graph<N, R>) -> Result<&[f32]> {
        if self.model.kind() == ModelKind::PartialObs {
            return Err(Error::CallWrongKind);
        }
        self.load_inputs(g)?;
        let (n, r) = (g.n_objects(), g.n_relations());
        let err = self.too_small();
        let model = &self.model;
        let rad = model.spec().dims.rel_attr as usize;
        let kind = model.kind();
        let regions = carve(&mut self.ws.arena, plan(model, n, r).sizes).ok_or(err)?;
        let [x, arena, out, ..] = regions;
        let gi = GraphIn {
            n,
            x,
            rel_attr: g.rel_attr_rows(),
            rad,
            recv: g.receivers(),
            send: g.senders(),
        };
        match kind {
            ModelKind::PropNet => {
                propnet::forward(model, 0, model.spec().steps as usize, &gi, arena, out)
            }
            _ => vanilla::forward(model, &gi, arena, out),
        }
        self.work.forward(model.cost(Pass::Dynamics, n, r));
        Ok(out)
    }

    /// The next raw states of one time step, written to `next` `(n_objects)` rows:
    /// `v' = predict * std_v + mean_v`, `p' = p + v' dt`; components past `2 * pos` are
    /// copied. Errors as [`Engine::predict`], or on a non-finite prediction (naming the
    /// first object); `next` is then unspecified.
    pub fn predict_next(&mut self, g: &Graph<N, R>, next: &mut [[f32; MAX_STATE]]) -> Result<()> {
        if self.model.kind() == ModelKind::PartialObs {
            return Err(Error::CallWrongKind);
        }
        let n = g.n_objects();
        if next.len() != n {
            return Err(Error::CallShape {
                what: "next",
                expected: n,
                found: next.len(),
            });
        }
        let spec = self.model.spec();
        // validate() guarantees state == 2 * pos <= MAX_STATE for the dynamics kinds.
        let pos = spec.dims.pos as usize;
        let dt = spec.dt;
        let vel = spec.velocity_stats();
        let out = self.predict(g)?;
        let mut bad = None;
        for (i, ((row, st), nx)) in out
            .chunks_exact(pos.max(1))
            .zip(g.state_rows())
            .zip(next.iter_mut())
            .enumerate()
        {
            *nx = *st;
            let (np, nv) = nx.split_at_mut(pos.min(MAX_STATE));
            let terms = row.iter().zip(vel.iter()).zip(st.iter());
            for (((o, s), x), (np, nv)) in terms.zip(np.iter_mut().zip(nv.iter_mut())) {
                let v = o * s.std + s.mean;
                let p = x + v * dt;
                if !(v.is_finite() && p.is_finite()) && bad.is_none() {
                    bad = Some(i);
                }
                *np = p;
                *nv = v;
            }
        }
        match bad {
            Some(index) => Err(Error::OutputNotFinite { index }),
            None => Ok(()),
        }
    }

    /// Advances the graph one time step (see [`Engine::predict_next`]). On error (including
    /// a non-finite prediction) the graph is unchanged.
    pub fn step(&mut self, g: &mut Graph<N, R>) -> Result<()> {
        let mut next = [[0f32; MAX_STATE]; N];
        let n = g.n_objects();
        self.predict_next(g, next.part_mut(..n))?;
        g.state_rows_mut().copy_from_slice(next.part(..n));
        Ok(())
    }

    fn encode_inner(&mut self, g: &Graph<N, R>, with_decode: bool) -> Result<Decoding<'_>> {
        if self.model.kind() != ModelKind::PartialObs {
            return Err(Error::CallWrongKind);
        }
        self.load_inputs(g)?;
        let (n, r) = (g.n_objects(), g.n_relations());
        let rad = self.model.spec().dims.rel_attr as usize;
        let z = self.model.spec().latent_width();
        let err = self.too_small();
        let model = &self.model;
        let regions = carve(&mut self.ws.arena, plan(model, n, r).sizes).ok_or(err)?;
        let [x, arena, _, enc, dec, latent, ..] = regions;
        let gi = GraphIn {
            n,
            x,
            rel_attr: g.rel_attr_rows(),
            rad,
            recv: g.receivers(),
            send: g.senders(),
        };
        partial::encode(model, &gi, arena, enc, latent);
        self.work.forward(model.cost(Pass::Encoder, n, r));
        if with_decode {
            let gd = GraphIn {
                n,
                x: enc.part(..n * z),
                ..gi
            };
            partial::decode(model, &gd, arena, dec);
            self.work.forward(model.cost(Pass::Decoder, n, r));
        }
        Ok(Decoding {
            per_object: enc,
            latent,
            decoded: if with_decode { dec } else { &[] },
        })
    }

    /// Partial observation: encodes the graph of visible objects (raw states; relations as
    /// the model was trained with) into per-object encodings and their summed latent.
    pub fn encode(&mut self, g: &Graph<N, R>) -> Result<Encoding<'_>> {
        let d = self.encode_inner(g, false)?;
        Ok(Encoding {
            per_object: d.per_object,
            latent: d.latent,
        })
    }

    /// Partial observation: [`Engine::encode`], then the decoder on the encodings.
    pub fn decode(&mut self, g: &Graph<N, R>) -> Result<Decoding<'_>> {
        self.encode_inner(g, true)
    }

    /// Partial observation: predicts the next latent `(latent)` from the last `history`
    /// latents (`(history, latent)`, oldest first) and raw actions (`(history, action)`).
    pub fn roll(&mut self, latents: &[f32], actions: &[f32]) -> Result<&[f32]> {
        if self.model.kind() != ModelKind::PartialObs {
            return Err(Error::CallWrongKind);
        }
        let spec = self.model.spec();
        let (h, z, a) = (
            spec.history as usize,
            spec.latent_width(),
            spec.dims.action as usize,
        );
        if latents.len() != h * z {
            return Err(Error::CallShape {
                what: "latents",
                expected: h * z,
                found: latents.len(),
            });
        }
        if actions.len() != h * a {
            return Err(Error::CallShape {
                what: "actions",
                expected: h * a,
                found: actions.len(),
            });
        }
        for (i, row) in latents.chunks_exact(z).enumerate() {
            if row.iter().any(|v| !v.is_finite()) {
                return Err(Error::InputNotFinite { index: i });
            }
        }
        for (i, row) in actions.chunks_exact(a.max(1)).enumerate() {
            if row.iter().any(|v| !v.is_finite()) {
                return Err(Error::InputNotFinite { index: i });
            }
        }
        let err = self.too_small();
        let model = &self.model;
        let norm = &model.spec().norm.action;
        let regions = carve(&mut self.ws.arena, plan(model, 0, 0).sizes).ok_or(err)?;
        let [.., input, ra, rb, out] = regions;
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
        partial::roll(model, input, ra, rb, out);
        self.work.forward(model.cost(Pass::Roller, 0, 0));
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::blob::{write_blob, Dims, Norm, PropNetShape, Stat};
    use crate::graph::GraphDims;
    use crate::ModelSpec;
    use heapless::Vec as HVec;

    #[repr(C, align(64))]
    struct Buf([u8; 8192]);

    /// Non-finite inputs are refused before any arithmetic, naming the object or relation.
    #[test]
    fn non_finite_inputs_are_refused() {
        let unit = Stat {
            mean: 0.0,
            std: 1.0,
        };
        let norm = Norm {
            attr: HVec::new(),
            state: HVec::from_slice(&[unit; 4]).unwrap(),
            action: HVec::new(),
        };
        let dims = Dims {
            attr: 0,
            state: 4,
            action: 0,
            rel_attr: 1,
            pos: 2,
        };
        let shape = PropNetShape {
            obj_enc: &[4],
            rel_enc: &[4],
            effect: 3,
            predictor: &[],
        };
        let spec = ModelSpec::propnet(dims, norm, 0.01, 1, &shape).unwrap();
        let n = spec.validate().unwrap();
        let w = [0.01f32; 512];
        let mut buf = Buf([0; 8192]);
        let len = write_blob(&spec, &w[..n], &mut buf.0).unwrap();
        let model = Model::from_blob(&buf.0[..len]).unwrap();
        let mut ws = Workspace::<4, 4, 1024>::new();
        let mut e = Engine::new(model, &mut ws).unwrap();
        let gd = GraphDims {
            attr: 0,
            state: 4,
            action: 0,
            rel_attr: 1,
        };
        let mut g = Graph::<4, 4>::new(gd).unwrap();
        g.add_object(&[0.0; 4], &[], &[]).unwrap();
        g.add_object(&[1.0, f32::NAN, 0.0, 0.0], &[], &[]).unwrap();
        g.add_relation(0, 1, &[0.0]).unwrap();
        assert_eq!(e.step(&mut g), Err(Error::InputNotFinite { index: 1 }));
        g.set_state(1, &[1.0, 0.0, 0.0, 0.0]).unwrap();
        g.add_relation(1, 0, &[f32::INFINITY]).unwrap();
        assert_eq!(
            e.predict(&g).err(),
            Some(Error::InputRelationNotFinite { index: 1 })
        );
        g.clear_relations();
        g.add_relation(1, 0, &[0.5]).unwrap();
        let before = g.state(1).unwrap()[0];
        e.step(&mut g).unwrap();
        assert!(g.state(1).unwrap()[0].is_finite() && g.state(1).unwrap()[0] != before);
    }
}

//! The core's backward pass (`Engine::predict_vjp` / `step_vjp` / `roll_vjp`) against
//! burn's autodiff on the same weights and against central finite differences, for every
//! model kind: gradients of a scalar loss with respect to states, actions, object
//! attributes and relation attributes agree to <= 1e-3 relative.

// Finite differences perturb one indexed entry at a time; index loops say so plainly.
#![allow(clippy::needless_range_loop)]

use burn::tensor::{Device, Int, Tensor, TensorData};
use propnet_core::graph::MAX_STATE;
use propnet_core::{Engine, Graph, GraphDims, GraphGrad, ModelKind, ModelSpec, Workspace};
use propnet_train::blobio::{encode, AlignedBlob};
use propnet_train::scene::Scene;
use propnet_train::synth::{random_weights, small_spec, Rng};
use propnet_train::train::model::{forward, Batch, Net};

const N: usize = 8;
const R: usize = 40;
const F: usize = 60_000;

/// A random case: a small model with non-trivial normalisation and a random graph.
struct Case {
    spec: ModelSpec,
    weights: Vec<f32>,
    blob: AlignedBlob,
    g: Graph<N, R>,
}

fn case(kind: ModelKind, scene: Scene, steps: u8, seed: u64) -> Case {
    let mut spec = small_spec(kind, scene, steps).unwrap();
    for (k, s) in spec.norm.state.iter_mut().enumerate() {
        s.mean = 0.3 * k as f32;
        s.std = 1.5 + k as f32;
    }
    for (k, s) in spec.norm.action.iter_mut().enumerate() {
        s.mean = -0.2;
        s.std = 0.7 + k as f32;
    }
    for s in spec.norm.attr.iter_mut() {
        s.std = 2.0;
    }
    let weights = random_weights(&spec, seed);
    let blob = encode(&spec, &weights).unwrap();
    let d = spec.dims;
    let dims = GraphDims {
        attr: d.attr as usize,
        state: d.state as usize,
        action: d.action as usize,
        rel_attr: d.rel_attr as usize,
    };
    let mut rng = Rng::new(seed ^ 0xabc);
    let n = 3 + rng.below(N - 3);
    let mut g: Graph<N, R> = Graph::new(dims).unwrap();
    for _ in 0..n {
        let a: Vec<f32> = (0..dims.attr).map(|_| rng.uniform_f32(-1.0, 1.0)).collect();
        let s: Vec<f32> = (0..dims.state)
            .map(|_| rng.uniform_f32(-3.0, 3.0))
            .collect();
        let ac: Vec<f32> = (0..dims.action)
            .map(|_| rng.uniform_f32(-1.0, 1.0))
            .collect();
        g.add_object(&s, &a, &ac).unwrap();
    }
    for _ in 0..(n + rng.below(R - n)) {
        let (a, b) = (rng.below(n), rng.below(n));
        let at: Vec<f32> = (0..dims.rel_attr)
            .map(|_| rng.uniform_f32(0.0, 1.0))
            .collect();
        g.add_relation(a, b, &at).unwrap();
    }
    Case {
        spec,
        weights,
        blob,
        g,
    }
}

/// `sum_i c_i * out_i` and the core's gradient of it with respect to every input.
fn core_grad(c: &Case, coef: &[f32]) -> GraphGrad<N, R> {
    let model = c.blob.model().unwrap();
    let mut ws = Box::new(Workspace::<N, R, F>::new());
    let mut e = Engine::new(model, &mut ws).unwrap();
    let mut grad = Box::new(GraphGrad::new());
    e.predict_vjp(&c.g, coef, &mut grad).unwrap();
    *grad
}

/// The relative error of `a` against `b`, with a floor of 1e-3 of the largest |b| (entries
/// that are zero up to rounding).
fn rel_err(a: f32, b: f32, scale: f32) -> f32 {
    (a - b).abs() / b.abs().max(1e-3 * scale).max(1e-12)
}

#[test]
fn backward_matches_burn_autodiff_for_every_kind() {
    let device = Device::flex().autodiff();
    let mut worst = 0f32;
    for (kind, scene, steps) in [
        (ModelKind::PropNet, Scene::Rope, 3u8),
        (ModelKind::PropNet, Scene::Cradle, 2),
        (ModelKind::PropNet, Scene::Rope, 1),
        (ModelKind::VanillaPropNet, Scene::Rope, 2),
        (ModelKind::VanillaPropNet, Scene::Cradle, 3),
        (ModelKind::Interaction, Scene::Cradle, 1),
        (ModelKind::Interaction, Scene::Rope, 1),
    ] {
        for seed in 0..4u64 {
            let c = case(kind, scene, steps, seed);
            let d = c.spec.dims;
            let (na, ns, nact, rad) = (
                d.attr as usize,
                d.state as usize,
                d.action as usize,
                d.rel_attr as usize,
            );
            let width = na + ns + nact;
            let n = c.g.n_objects();
            let r = c.g.n_relations();
            let mut x = Vec::new();
            for i in 0..n {
                let norm = &c.spec.norm;
                let rows = [
                    (c.g.attr(i).unwrap(), &norm.attr[..]),
                    (c.g.state(i).unwrap(), &norm.state[..]),
                    (c.g.action(i).unwrap(), &norm.action[..]),
                ];
                for (vals, st) in rows {
                    x.extend(
                        vals.iter()
                            .zip(st.iter())
                            .map(|(v, s)| (v - s.mean) / s.std),
                    );
                }
            }
            let (mut recv, mut send, mut ra) = (Vec::new(), Vec::new(), Vec::new());
            for k in 0..r {
                let (a, b) = c.g.relation(k).unwrap();
                recv.push(a as i64);
                send.push(b as i64);
                ra.extend_from_slice(&c.g.relation_attr(k).unwrap()[..rad]);
            }
            let xt = Tensor::<2>::from_data(TensorData::new(x, [n, width]), &device).require_grad();
            let rt = Tensor::<2>::from_data(TensorData::new(ra, [r, rad]), &device).require_grad();
            let batch = Batch {
                x: xt.clone(),
                rel_attr: rt.clone(),
                recv: Tensor::<1, Int>::from_data(TensorData::new(recv, [r]), &device),
                send: Tensor::<1, Int>::from_data(TensorData::new(send, [r]), &device),
                n,
            };
            let net = Net::from_weights(&c.spec, &c.weights, &device);
            let out = forward(&net, &c.spec, &batch).unwrap();
            let pos = out.dims()[1];
            let mut rng = Rng::new(seed + 77);
            let coef: Vec<f32> = (0..n * pos).map(|_| rng.uniform_f32(-1.0, 1.0)).collect();
            let ct = Tensor::<2>::from_data(TensorData::new(coef.clone(), [n, pos]), &device);
            let grads = (out * ct).sum().backward();
            let gx: Vec<f32> = xt
                .grad(&grads)
                .unwrap()
                .into_data()
                .try_to_vec::<f32>()
                .unwrap();
            let gr: Vec<f32> = match rt.grad(&grads) {
                Some(t) => t.into_data().try_to_vec::<f32>().unwrap(),
                None => vec![0.0; r * rad],
            };
            let core = core_grad(&c, &coef);
            // burn's gradients are with respect to normalised inputs: raw = norm / std.
            let mut pairs = Vec::new();
            let norm = &c.spec.norm;
            for i in 0..n {
                let row = &gx[i * width..(i + 1) * width];
                let parts = [
                    ("attr", &core.attr[i][..na], &row[..na], &norm.attr[..]),
                    (
                        "state",
                        &core.state[i][..ns],
                        &row[na..na + ns],
                        &norm.state[..],
                    ),
                    (
                        "action",
                        &core.action[i][..nact],
                        &row[na + ns..],
                        &norm.action[..],
                    ),
                ];
                for (what, ours, theirs, st) in parts {
                    for (k, ((a, b), s)) in ours.iter().zip(theirs).zip(st).enumerate() {
                        pairs.push((what, i, k, *a, *b / s.std));
                    }
                }
            }
            for k in 0..r {
                for j in 0..rad {
                    pairs.push(("rel_attr", k, j, core.rel_attr[k][j], gr[k * rad + j]));
                }
            }
            let scale = pairs.iter().map(|p| p.4.abs()).fold(0f32, f32::max);
            assert!(scale > 0.0, "{kind:?} seed {seed}: all gradients are zero");
            for (what, i, k, a, b) in &pairs {
                let err = rel_err(*a, *b, scale);
                worst = worst.max(err);
                assert!(
                    err <= 1e-3,
                    "{kind:?} L={steps} seed {seed} d/d {what}[{i}][{k}]: core {a} burn {b} (rel {err:e})"
                );
            }
        }
    }
    eprintln!("core vs burn gradients: worst relative error {worst:e}");
}

/// Makes every ReLU of the case's model active on its inputs: weights |w| / sqrt(n_in)
/// (each output's weights sum to at most 1); biases 4 on the first layer of every MLP, so its
/// pre-activations are positive for inputs in [-3, 3], and 0.01 elsewhere, where inputs are
/// outputs of ReLUs (non-negative) times non-negative weights. The model is then affine near
/// the inputs, and activations stay small (so f32 rounding of a loss stays small too).
fn make_all_active(c: &mut Case) {
    let mut first = vec![false; c.spec.layers.len()];
    let mut k = 0;
    for &count in c.spec.mlps.iter() {
        if let Some(f) = first.get_mut(k) {
            *f = true;
        }
        k += count as usize;
    }
    let mut off = 0;
    for (l, is_first) in c.spec.layers.iter().zip(&first) {
        let (i, o) = (l.n_in as usize, l.n_out as usize);
        for w in &mut c.weights[off..off + i * o] {
            *w = w.abs() / (i as f32).sqrt();
        }
        for b in &mut c.weights[off + i * o..off + i * o + o] {
            *b = if *is_first { 4.0 } else { 0.01 };
        }
        off += i * o + o;
    }
    c.blob = encode(&c.spec, &c.weights).unwrap();
}

/// `sum_i c_i . next_state_i` after one `Engine::step`, in f64.
fn step_loss(c: &Case, g: &Graph<N, R>, coef: &[[f32; MAX_STATE]]) -> f64 {
    let model = c.blob.model().unwrap();
    let mut ws = Box::new(Workspace::<N, R, F>::new());
    let mut e = Engine::new(model, &mut ws).unwrap();
    let mut g = g.clone();
    e.step(&mut g).unwrap();
    let s = c.spec.dims.state as usize;
    (0..g.n_objects())
        .map(|i| {
            let st = g.state(i).unwrap();
            (0..s)
                .map(|k| st[k] as f64 * coef[i][k] as f64)
                .sum::<f64>()
        })
        .sum()
}

#[test]
fn step_gradient_matches_finite_differences() {
    let mut worst = 0f64;
    let mut checked = 0;
    let mut all_kinks = 0;
    for (kind, scene, steps) in [
        (ModelKind::PropNet, Scene::Rope, 3u8),
        (ModelKind::PropNet, Scene::Cradle, 2),
        (ModelKind::VanillaPropNet, Scene::Rope, 2),
        (ModelKind::Interaction, Scene::Cradle, 1),
    ] {
        for (seed, active) in [(0u64, true), (1, true), (0, false), (1, false), (2, false)] {
            let mut c = case(kind, scene, steps, seed);
            if active {
                make_all_active(&mut c);
            }
            let n = c.g.n_objects();
            let s = c.spec.dims.state as usize;
            let mut rng = Rng::new(seed + 5);
            let coef: Vec<[f32; MAX_STATE]> = (0..n)
                .map(|_| {
                    core::array::from_fn(|k| {
                        if k < s {
                            rng.uniform_f32(-1.0, 1.0)
                        } else {
                            0.0
                        }
                    })
                })
                .collect();
            let model = c.blob.model().unwrap();
            let mut ws = Box::new(Workspace::<N, R, F>::new());
            let mut e = Engine::new(model, &mut ws).unwrap();
            let mut grad = Box::new(GraphGrad::new());
            e.step_vjp(&c.g, &coef, &mut grad).unwrap();
            // Each input of each object, one at a time, central differences at d = 0.1, 0.025
            // and 0.00625 in raw units; the best of the three counts. The models are
            // piecewise linear, so a difference is exact (up to f32 rounding of the loss)
            // unless it crosses a ReLU kink. With every ReLU active (`make_all_active`) the
            // model is affine there and every input must agree to 1e-3; with random weights,
            // kinks lie within the smallest step at some inputs, and at least two thirds
            // must agree to 1e-3.
            let d = c.spec.dims;
            let mut kinks = 0;
            let mut total = 0;
            // Errors are relative to the largest gradient of the case (the infinity norm of
            // the gradient vector): f32 rounding of the loss makes differences noisy at
            // about 1e-5 of it, so element-wise ratios of tiny entries would measure noise.
            let largest = (0..n)
                .flat_map(|i| {
                    grad.state[i]
                        .iter()
                        .chain(&grad.action[i])
                        .chain(&grad.attr[i])
                })
                .fold(0f32, |m, v| m.max(v.abs()));
            let floor = largest as f64;
            for i in 0..n {
                for (what, len) in [("state", d.state), ("action", d.action), ("attr", d.attr)] {
                    for k in 0..len as usize {
                        let fd_at = |h: f32| {
                            let (mut gp, mut gm) = (c.g.clone(), c.g.clone());
                            let bump = |g: &mut Graph<N, R>, v: f32| match what {
                                "state" => {
                                    let mut st = g.state(i).unwrap()[..s].to_vec();
                                    st[k] += v;
                                    g.set_state(i, &st).unwrap();
                                }
                                "action" => {
                                    let mut a = g.action(i).unwrap()[..len as usize].to_vec();
                                    a[k] += v;
                                    g.set_action(i, &a).unwrap();
                                }
                                _ => {
                                    let mut a = g.attr(i).unwrap()[..len as usize].to_vec();
                                    a[k] += v;
                                    g.set_attr(i, &a).unwrap();
                                }
                            };
                            bump(&mut gp, h);
                            bump(&mut gm, -h);
                            (step_loss(&c, &gp, &coef) - step_loss(&c, &gm, &coef))
                                / (2.0 * h as f64)
                        };
                        let an = match what {
                            "state" => grad.state[i][k],
                            "action" => grad.action[i][k],
                            _ => grad.attr[i][k],
                        } as f64;
                        let fds = [fd_at(0.1), fd_at(0.025), fd_at(0.00625)];
                        let scale = floor.max(1e-12);
                        let err = fds
                            .iter()
                            .map(|f| (an - f).abs() / scale)
                            .fold(f64::INFINITY, f64::min);
                        total += 1;
                        if err > 1e-3 {
                            kinks += 1;
                        }
                        worst = worst.max(err);
                        checked += 1;
                        if active {
                            assert!(
                                err <= 1e-3,
                                "{kind:?} seed {seed} (all ReLUs active) d/d {what}[{i}][{k}]: analytic {an} fd {fds:?} (rel {err:e})"
                            );
                        }
                    }
                }
            }
            assert!(
                kinks * 3 <= total,
                "{kind:?} seed {seed}: {kinks}/{total} inputs differ by more than 1e-3"
            );
            all_kinks += kinks;
        }
    }
    eprintln!(
        "step gradient vs finite differences: {checked} inputs, {all_kinks} above 1e-3, worst {worst:e}"
    );
}

/// Back-propagation through a rollout (`Planner::cost_and_grad`: per-step states kept,
/// activations recomputed) against central finite differences of the rollout cost, with
/// respect to the plan and the initial states, on models with every ReLU active.
#[test]
fn rollout_gradient_matches_finite_differences() {
    use propnet_core::control::{GoalL2, Planner};
    const T: usize = 6;
    let mut worst = 0f64;
    for (kind, scene, steps) in [
        (ModelKind::PropNet, Scene::Rope, 2u8),
        (ModelKind::VanillaPropNet, Scene::Rope, 2),
        (ModelKind::Interaction, Scene::Rope, 1),
    ] {
        let mut c = case(kind, scene, steps, 3);
        make_all_active(&mut c);
        let n = c.g.n_objects();
        let model = c.blob.model().unwrap();
        let mut ws = Box::new(Workspace::<N, R, F>::new());
        let mut e = Engine::new(model, &mut ws).unwrap();
        let mut rng = Rng::new(11);
        let mut goal = GoalL2::<N> {
            goal: core::array::from_fn(|_| {
                [rng.uniform_f32(-3.0, 3.0), rng.uniform_f32(-3.0, 3.0)]
            }),
            mask: core::array::from_fn(|i| i < n),
            horizon: T,
            running: 0.1,
        };
        let mut p = Box::new(Planner::<N, R, T>::new(c.g.dims()));
        let na = c.g.dims().action;
        for step in p.plan_mut().iter_mut() {
            for row in step.iter_mut().take(n) {
                for a in row.iter_mut().take(na) {
                    *a = rng.uniform_f32(-1.0, 1.0);
                }
            }
        }
        let base = p.cost_and_grad(&mut e, &mut (), &c.g, &mut goal).unwrap() as f64;
        let dplan = *p.plan_grad();
        let dinit = *p.initial_state_grad();
        let largest = dplan
            .iter()
            .flatten()
            .flatten()
            .chain(dinit.iter().flatten())
            .fold(0f32, |m, v| m.max(v.abs())) as f64;
        assert!(largest > 0.0 && base.is_finite());
        let h = 0.05f32;
        // Plan entries: every step, two objects, every action component.
        for t in 0..T {
            for i in [0, n - 1] {
                for k in 0..na {
                    let mut cost_at = |v: f32| {
                        let mut q = p.clone();
                        q.plan_mut()[t][i][k] += v;
                        q.cost(&mut e, &mut (), &c.g, &mut goal).unwrap() as f64
                    };
                    let fd = (cost_at(h) - cost_at(-h)) / (2.0 * h as f64);
                    let err = (dplan[t][i][k] as f64 - fd).abs() / largest;
                    worst = worst.max(err);
                    assert!(
                        err <= 1e-3,
                        "{kind:?} d cost / d plan[{t}][{i}][{k}]: bptt {} fd {fd} (rel {err:e})",
                        dplan[t][i][k]
                    );
                }
            }
        }
        // Initial states.
        let s = c.g.dims().state;
        for i in 0..n {
            for k in 0..s {
                let cost_at = |v: f32| {
                    let mut g = c.g.clone();
                    let mut st = g.state(i).unwrap()[..s].to_vec();
                    st[k] += v;
                    g.set_state(i, &st).unwrap();
                    let mut q = p.clone();
                    let model = c.blob.model().unwrap();
                    let mut ws = Box::new(Workspace::<N, R, F>::new());
                    let mut e2 = Engine::new(model, &mut ws).unwrap();
                    q.cost(&mut e2, &mut (), &g, &mut goal.clone()).unwrap() as f64
                };
                let fd = (cost_at(h) - cost_at(-h)) / (2.0 * h as f64);
                let err = (dinit[i][k] as f64 - fd).abs() / largest;
                worst = worst.max(err);
                assert!(
                    err <= 1e-3,
                    "{kind:?} d cost / d state0[{i}][{k}]: bptt {} fd {fd} (rel {err:e})",
                    dinit[i][k]
                );
            }
        }
    }
    eprintln!("rollout (T = {T}) gradient vs finite differences: worst relative error {worst:e}");
}

/// The partial-observation model's gradients: `encode_vjp` (latent with respect to the
/// visible boxes' states) and `roll_vjp` (next latent with respect to the latent and action
/// history) against central finite differences, every ReLU active (the model is affine
/// there, so large steps are exact and keep f32 rounding of the loss small: 1.0 on the
/// states, which stay within [-3, 3], 0.5 elsewhere):
/// the roller to 1e-3 of the largest gradient, the encoder to 5e-3 (rounding-limited).
#[test]
fn partial_observation_gradients_match_finite_differences() {
    let mut c = {
        let spec = small_spec(ModelKind::PartialObs, Scene::Box, 2).unwrap();
        let weights = random_weights(&spec, 8);
        let blob = encode(&spec, &weights).unwrap();
        let mut g: Graph<N, R> = Graph::new(spec.graph_dims()).unwrap();
        let mut rng = Rng::new(21);
        let s = spec.graph_dims().state;
        for _ in 0..4 {
            let st: Vec<f32> = (0..s).map(|_| rng.uniform_f32(-2.0, 2.0)).collect();
            g.add_object(&st, &[], &[]).unwrap();
        }
        for i in 0..4 {
            for j in 0..4 {
                g.add_relation(i, j, &[0.0]).unwrap();
            }
        }
        Case {
            spec,
            weights,
            blob,
            g,
        }
    };
    make_all_active(&mut c);
    let model = c.blob.model().unwrap();
    let mut ws = Box::new(Workspace::<N, R, F>::new());
    let mut e = Engine::new(model, &mut ws).unwrap();
    let z = c.spec.latent_width();
    let mut rng = Rng::new(5);
    let coef: Vec<f32> = (0..z).map(|_| rng.uniform_f32(-1.0, 1.0)).collect();
    let latent_loss = |e: &mut Engine<'_, '_, N, R, F>, g: &Graph<N, R>| -> f64 {
        let enc = e.encode(g).unwrap();
        enc.latent
            .iter()
            .zip(&coef)
            .map(|(a, b)| *a as f64 * *b as f64)
            .sum()
    };
    let mut grad = Box::new(GraphGrad::new());
    e.encode_vjp(&c.g, &coef, &mut grad).unwrap();
    let s = c.g.dims().state;
    let largest = (0..4)
        .flat_map(|i| grad.state[i][..s].to_vec())
        .fold(0f32, |m, v| m.max(v.abs())) as f64;
    assert!(largest > 0.0);
    let mut worst = 0f64;
    for i in 0..4 {
        for k in 0..s {
            let h = 1.0f32;
            let mut at = |v: f32| {
                let mut g = c.g.clone();
                let mut st = g.state(i).unwrap()[..s].to_vec();
                st[k] += v;
                g.set_state(i, &st).unwrap();
                latent_loss(&mut e, &g)
            };
            let fd = (at(h) - at(-h)) / (2.0 * h as f64);
            let err = (grad.state[i][k] as f64 - fd).abs() / largest;
            worst = worst.max(err);
            // The latent's components are ~1e4 times this gradient, so f32 rounding of the
            // loss limits differences to ~2e-3 of it here; the same module backward is
            // checked against burn to 1e-4 in `backward_matches_burn_autodiff_for_every_kind`.
            assert!(
                err <= 5e-3,
                "encode d/d state[{i}][{k}]: vjp {} fd {fd} (largest {largest})",
                grad.state[i][k]
            );
        }
    }
    let worst_enc = worst;
    worst = 0.0;
    // Roller: next latent from the history of latents and actions.
    let hist = c.spec.history as usize;
    let a = c.spec.dims.action as usize;
    let lat: Vec<f32> = (0..hist * z).map(|_| rng.uniform_f32(0.0, 2.0)).collect();
    let act: Vec<f32> = (0..hist * a).map(|_| rng.uniform_f32(-1.0, 1.0)).collect();
    let mut dl = vec![0f32; hist * z];
    let mut da = vec![0f32; hist * a];
    e.roll_vjp(&lat, &act, &coef, &mut dl, &mut da).unwrap();
    let roll_loss = |e: &mut Engine<'_, '_, N, R, F>, l: &[f32], ac: &[f32]| -> f64 {
        let out = e.roll(l, ac).unwrap();
        out.iter()
            .zip(&coef)
            .map(|(x, y)| *x as f64 * *y as f64)
            .sum()
    };
    let largest = dl.iter().chain(&da).fold(0f32, |m, v| m.max(v.abs())) as f64;
    assert!(largest > 0.0);
    let h = 0.5f32;
    for j in 0..hist * z {
        let (mut p, mut m) = (lat.clone(), lat.clone());
        p[j] += h;
        m[j] -= h;
        let fd = (roll_loss(&mut e, &p, &act) - roll_loss(&mut e, &m, &act)) / (2.0 * h as f64);
        let err = (dl[j] as f64 - fd).abs() / largest;
        worst = worst.max(err);
        assert!(err <= 1e-3, "roll d/d latent[{j}]: vjp {} fd {fd}", dl[j]);
    }
    for j in 0..hist * a {
        let (mut p, mut m) = (act.clone(), act.clone());
        p[j] += h;
        m[j] -= h;
        let fd = (roll_loss(&mut e, &lat, &p) - roll_loss(&mut e, &lat, &m)) / (2.0 * h as f64);
        let err = (da[j] as f64 - fd).abs() / largest;
        worst = worst.max(err);
        assert!(err <= 1e-3, "roll d/d action[{j}]: vjp {} fd {fd}", da[j]);
    }
    eprintln!("partial observation: encode worst {worst_enc:e}, roll worst {worst:e}");
}

/// The partial-observation model's gradient calls against burn's autodiff on the same
/// random weights: `encode_vjp` (the latent's gradient with respect to the visible boxes'
/// states, through the encoder module and the sum) and `roll_vjp` (the next latent's with
/// respect to the latent and action history), 4 seeds, to <= 1e-3 relative.
#[test]
fn partial_observation_gradients_match_burn_autodiff() {
    use propnet_train::train::model::{mlp_forward, propnet_module};
    let device = Device::flex().autodiff();
    let mut worst = 0f32;
    for seed in 0..4u64 {
        let spec = small_spec(ModelKind::PartialObs, Scene::Box, 2).unwrap();
        let weights = random_weights(&spec, 30 + seed);
        let blob = encode(&spec, &weights).unwrap();
        let dims = spec.graph_dims();
        let s = dims.state;
        let nobj = 5;
        let mut g: Graph<N, R> = Graph::new(dims).unwrap();
        let mut rng = Rng::new(seed + 40);
        let mut x = Vec::new();
        for _ in 0..nobj {
            let st: Vec<f32> = (0..s).map(|_| rng.uniform_f32(-2.0, 2.0)).collect();
            x.extend(
                st.iter()
                    .zip(&spec.norm.state)
                    .map(|(v, n)| (v - n.mean) / n.std),
            );
            g.add_object(&st, &[], &[]).unwrap();
        }
        let (mut recv, mut send) = (Vec::new(), Vec::new());
        for i in 0..nobj {
            for j in 0..nobj {
                g.add_relation(i, j, &[0.0]).unwrap();
                recv.push(i as i64);
                send.push(j as i64);
            }
        }
        let nr = recv.len();
        let z = spec.latent_width();
        let coef: Vec<f32> = (0..z).map(|_| rng.uniform_f32(-1.0, 1.0)).collect();
        let model = blob.model().unwrap();
        let mut ws = Box::new(Workspace::<N, R, F>::new());
        let mut e = Engine::new(model, &mut ws).unwrap();
        let net = Net::from_weights(&spec, &weights, &device);
        let ct = Tensor::<2>::from_data(TensorData::new(coef.clone(), [1, z]), &device);
        let mut check = |what: &str, ours: &[f32], theirs: &[f32]| {
            let scale = theirs.iter().fold(0f32, |m, v| m.max(v.abs()));
            assert!(scale > 0.0, "seed {seed}: {what} gradients are all zero");
            for (k, (a, b)) in ours.iter().zip(theirs).enumerate() {
                let err = rel_err(*a, *b, scale);
                worst = worst.max(err);
                assert!(err <= 1e-3, "seed {seed} {what}[{k}]: core {a} burn {b}");
            }
        };
        // Encoder: latent = sum of the module's per-object outputs.
        let xt = Tensor::<2>::from_data(TensorData::new(x, [nobj, s]), &device).require_grad();
        let batch = Batch {
            x: xt.clone(),
            rel_attr: Tensor::zeros([nr, 1], &device),
            recv: Tensor::<1, Int>::from_data(TensorData::new(recv, [nr]), &device),
            send: Tensor::<1, Int>::from_data(TensorData::new(send, [nr]), &device),
            n: nobj,
        };
        let enc = propnet_module(&net, &spec, 0, spec.steps as usize, xt.clone(), &batch);
        let grads = (enc.sum_dim(0) * ct.clone()).sum().backward();
        let gx: Vec<f32> = xt.grad(&grads).unwrap().into_data().try_to_vec().unwrap();
        let theirs: Vec<f32> = gx
            .chunks_exact(s)
            .flat_map(|row| row.iter().zip(&spec.norm.state).map(|(v, n)| v / n.std))
            .collect();
        let mut grad = Box::new(GraphGrad::new());
        e.encode_vjp(&g, &coef, &mut grad).unwrap();
        let ours: Vec<f32> = (0..nobj)
            .flat_map(|i| grad.state[i][..s].to_vec())
            .collect();
        check("encode d/d state", &ours, &theirs);
        // Roller: [latents (history * z), normalised actions (history * a)] -> next latent.
        let hist = spec.history as usize;
        let a = spec.dims.action as usize;
        let lat: Vec<f32> = (0..hist * z).map(|_| rng.uniform_f32(0.0, 2.0)).collect();
        let act: Vec<f32> = (0..hist * a).map(|_| rng.uniform_f32(-1.0, 1.0)).collect();
        let act_norm: Vec<f32> = act
            .chunks_exact(a)
            .flat_map(|row| {
                row.iter()
                    .zip(&spec.norm.action)
                    .map(|(v, n)| (v - n.mean) / n.std)
            })
            .collect();
        let lt = Tensor::<2>::from_data(TensorData::new(lat.clone(), [1, hist * z]), &device)
            .require_grad();
        let at = Tensor::<2>::from_data(TensorData::new(act_norm, [1, hist * a]), &device)
            .require_grad();
        let out = mlp_forward(
            &net,
            &spec,
            10,
            Tensor::cat(vec![lt.clone(), at.clone()], 1),
        );
        let grads = (out * ct).sum().backward();
        let gl: Vec<f32> = lt.grad(&grads).unwrap().into_data().try_to_vec().unwrap();
        let ga: Vec<f32> = at.grad(&grads).unwrap().into_data().try_to_vec().unwrap();
        let ga_raw: Vec<f32> = ga
            .chunks_exact(a)
            .flat_map(|row| row.iter().zip(&spec.norm.action).map(|(v, n)| v / n.std))
            .collect();
        let mut dl = vec![0f32; hist * z];
        let mut da = vec![0f32; hist * a];
        e.roll_vjp(&lat, &act, &coef, &mut dl, &mut da).unwrap();
        check("roll d/d latent", &dl, &gl);
        check("roll d/d action", &da, &ga_raw);
    }
    eprintln!("partial observation vs burn: worst relative error {worst:e}");
}

//! The core's planner and online adaptation on small random models: shooting lowers the
//! cost within its fixed budget and keeps the bounds, a warm start shifts the plan, MPC
//! re-plans every step, and adaptation recovers perturbed attributes from observations.

// Objects are addressed by index in graph and plan alike.
#![allow(clippy::needless_range_loop)]

use propnet_core::control::{
    adapt_attribute_scale, adapt_attributes, CheckpointedRollout, GoalL2, Objective, PlanConfig,
    Planner, TargetHeight,
};
use propnet_core::graph::{MAX_ACTION, MAX_ATTR, MAX_STATE};
use propnet_core::{Engine, Graph, GraphDims, GraphGrad, ModelKind, Workspace};
use propnet_train::blobio::encode;
use propnet_train::scene::Scene;
use propnet_train::synth::{random_weights, small_spec, Rng};

const N: usize = 8;
const R: usize = 40;
const F: usize = 60_000;
const T: usize = 8;

fn rope_like(kind: ModelKind, seed: u64) -> (propnet_train::blobio::AlignedBlob, Graph<N, R>) {
    let mut spec = small_spec(
        kind,
        Scene::Rope,
        if kind == ModelKind::Interaction { 1 } else { 2 },
    )
    .unwrap();
    // A unit time step and a finely resolved radius attribute, so that actions move the
    // objects and attributes change predictions noticeably.
    spec.dt = 1.0;
    spec.norm.attr[2].std = 0.05;
    let blob = encode(&spec, &random_weights(&spec, seed)).unwrap();
    let d = spec.dims;
    let dims = GraphDims {
        attr: d.attr as usize,
        state: d.state as usize,
        action: d.action as usize,
        rel_attr: d.rel_attr as usize,
    };
    let mut g = Graph::new(dims).unwrap();
    let mut rng = Rng::new(seed);
    for i in 0..6 {
        let s = [i as f32 * 0.5, rng.uniform_f32(-0.5, 0.5), 0.0, 0.0];
        let a = [1.0, 0.0, 0.5];
        g.add_object(&s, &a[..dims.attr], &[0.0, 0.0][..dims.action])
            .unwrap();
    }
    for i in 0..5 {
        g.add_relation(i, i + 1, &[0.0, 1.0, 0.0][..dims.rel_attr])
            .unwrap();
        g.add_relation(i + 1, i, &[0.0, 1.0, 0.0][..dims.rel_attr])
            .unwrap();
    }
    (blob, g)
}

#[test]
fn shooting_lowers_the_cost_within_bounds_and_mpc_replans() {
    for kind in [
        ModelKind::PropNet,
        ModelKind::VanillaPropNet,
        ModelKind::Interaction,
    ] {
        let (blob, g) = rope_like(kind, 3);
        let model = blob.model().unwrap();
        let mut ws = Box::new(Workspace::<N, R, F>::new());
        let mut e = Engine::new(model, &mut ws).unwrap();
        let mut controlled = [false; N];
        controlled[4] = true;
        controlled[5] = true;
        let cfg = PlanConfig::<N> {
            iters: 30,
            lr: 0.2,
            controlled,
            lo: [-1.0; MAX_ACTION],
            hi: [1.0; MAX_ACTION],
            evaluate_last: true,
        };
        // A reachable goal: where the model takes objects 4 and 5 under a random plan.
        let mut p = Box::new(Planner::<N, R, T>::new(g.dims()));
        let mut rng = Rng::new(17);
        for step in p.plan_mut().iter_mut() {
            for i in [4, 5] {
                step[i] = [
                    rng.uniform_f32(-1.0, 1.0),
                    rng.uniform_f32(-1.0, 1.0),
                    0.0,
                    0.0,
                ];
            }
        }
        p.rollout(&mut e, &mut (), &g).unwrap();
        let end = p.trajectory()[T - 1];
        let mut goal = GoalL2::<N> {
            goal: core::array::from_fn(|i| [end[i][0], end[i][1]]),
            mask: core::array::from_fn(|i| i == 4 || i == 5),
            horizon: T,
            running: 0.0,
        };
        *p.plan_mut() = [[[0.0; MAX_ACTION]; N]; T];
        // An uncontrolled object's action must be left as set.
        p.plan_mut()[2][1] = [0.7, -0.7, 0.0, 0.0];
        let rep = p.optimize(&mut e, &mut (), &g, &mut goal, &cfg).unwrap();
        assert_eq!(rep.iters, 30);
        assert!(
            rep.best_cost < 0.6 * rep.initial_cost,
            "{kind:?}: cost {} -> {}",
            rep.initial_cost,
            rep.best_cost
        );
        let again = p.cost(&mut e, &mut (), &g, &mut goal).unwrap();
        assert_eq!(
            again.to_bits(),
            rep.best_cost.to_bits(),
            "the kept plan is the best one"
        );
        for (t, step) in p.plan().iter().enumerate() {
            for (i, row) in step.iter().enumerate() {
                if controlled[i] {
                    assert!(
                        row.iter().all(|a| (-1.0..=1.0).contains(a)),
                        "{kind:?} step {t}: {row:?}"
                    );
                } else if (t, i) == (2, 1) {
                    assert_eq!(*row, [0.7, -0.7, 0.0, 0.0]);
                } else {
                    assert_eq!(*row, [0.0; MAX_ACTION]);
                }
            }
        }
        // Warm start: the plan moves one step earlier, the last step repeats.
        let before = *p.plan();
        p.shift();
        for t in 0..T - 1 {
            assert_eq!(p.plan()[t], before[t + 1]);
        }
        assert_eq!(p.plan()[T - 1], before[T - 1]);
        // Receding horizon against the model itself as the plant: apply, observe, re-plan.
        let mut plant = g.clone();
        let start = p.cost(&mut e, &mut (), &plant, &mut goal).unwrap();
        let short = PlanConfig {
            iters: 5,
            ..cfg.clone()
        };
        for _ in 0..4 {
            p.optimize(&mut e, &mut (), &plant, &mut goal, &short)
                .unwrap();
            let act = *p.first_action();
            for i in 0..plant.n_objects() {
                plant.set_action(i, &act[i][..2]).unwrap();
            }
            e.step(&mut plant).unwrap();
            p.shift();
        }
        let end = p.cost(&mut e, &mut (), &plant, &mut goal).unwrap();
        assert!(end.is_finite() && start.is_finite());
    }
}

/// The cost of a rollout without controls and its gradient with respect to the initial
/// states and the attributes, through a checkpointed rollout of `C` checkpoints of `S` steps
/// over `h` steps: (cost, cost with gradient, initial-state gradient, attribute gradient).
fn checkpointed<const C: usize, const S: usize>(
    e: &mut Engine<'_, '_, N, R, F>,
    g: &Graph<N, R>,
    h: usize,
    obj: &mut impl Objective<N>,
) -> (f32, f32, [[f32; MAX_STATE]; N], [[f32; MAX_ATTR]; N]) {
    let mut ck = Box::new(CheckpointedRollout::<N, R, C, S>::new(g.dims()));
    assert_eq!(ck.set_horizon(h), h);
    let c = ck.cost(e, &mut (), g, obj).unwrap();
    let cg = ck.cost_and_grad(e, &mut (), g, obj).unwrap();
    (c, cg, *ck.initial_state_grad(), *ck.attr_grad())
}

/// The same through a planner with its zero plan.
fn planned<const H: usize>(
    planner: &mut Planner<N, R, H>,
    e: &mut Engine<'_, '_, N, R, F>,
    g: &Graph<N, R>,
    obj: &mut impl Objective<N>,
) -> (f32, f32, [[f32; MAX_STATE]; N], [[f32; MAX_ATTR]; N]) {
    let c = planner.cost(e, &mut (), g, obj).unwrap();
    let cg = planner.cost_and_grad(e, &mut (), g, obj).unwrap();
    (c, cg, *planner.initial_state_grad(), *planner.attr_grad())
}

#[test]
fn a_checkpointed_rollout_gives_the_planners_bits() {
    const H: usize = 12;
    let (blob, g) = rope_like(ModelKind::PropNet, 9);
    let model = blob.model().unwrap();
    let mut ws = Box::new(Workspace::<N, R, F>::new());
    let mut e = Engine::new(model, &mut ws).unwrap();
    let mut goal = GoalL2::<N> {
        goal: core::array::from_fn(|i| [i as f32 * 0.5 + 0.3, 0.4]),
        mask: core::array::from_fn(|i| i >= 3),
        horizon: H,
        running: 0.1,
    };
    let mut peak = TargetHeight::new(5, 1, 2.0).apex(9.8);
    for h in [H, 7] {
        goal.horizon = h;
        let mut planner = Box::new(Planner::<N, R, H>::new(g.dims()));
        planner.set_horizon(h);
        let bits = |r: (f32, f32, [[f32; MAX_STATE]; N], [[f32; MAX_ATTR]; N])| {
            let f = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            (
                r.0.to_bits(),
                r.1.to_bits(),
                f(r.2.as_flattened()),
                f(r.3.as_flattened()),
            )
        };
        let w_goal = bits(planned(&mut planner, &mut e, &g, &mut goal));
        let w_peak = bits(planned(&mut planner, &mut e, &g, &mut peak));
        assert!(w_goal.0 > 0 && w_peak.0 > 0);
        assert!(
            w_goal.2.iter().any(|&b| f32::from_bits(b) != 0.0),
            "a gradient flows"
        );
        // Every state kept; segments of 3 and 4; a last segment cut short; one checkpoint.
        let layouts = [
            bits(checkpointed::<12, 1>(&mut e, &g, h, &mut goal)),
            bits(checkpointed::<4, 3>(&mut e, &g, h, &mut goal)),
            bits(checkpointed::<3, 4>(&mut e, &g, h, &mut goal)),
            bits(checkpointed::<3, 5>(&mut e, &g, h, &mut goal)),
            bits(checkpointed::<1, 12>(&mut e, &g, h, &mut goal)),
        ];
        for (k, got) in layouts.iter().enumerate() {
            assert_eq!(got, &w_goal, "goal, horizon {h}, layout {k}");
        }
        assert_eq!(bits(checkpointed::<4, 3>(&mut e, &g, h, &mut peak)), w_peak);
        assert_eq!(bits(checkpointed::<3, 5>(&mut e, &g, h, &mut peak)), w_peak);
    }
    let mut ck = CheckpointedRollout::<N, R, 3, 4>::new(g.dims());
    assert_eq!(ck.set_horizon(0), 1, "at least one step");
    assert_eq!(ck.set_horizon(100), 12, "at most C × S");
}

/// A planner of capacity `T` shortened to `h` steps plans bit for bit as a planner of
/// capacity `h`, and leaves the plan's later steps as they were.
#[test]
fn a_shortened_horizon_plans_as_a_planner_of_that_length() {
    const H: usize = 5;
    let (blob, g) = rope_like(ModelKind::PropNet, 4);
    let model = blob.model().unwrap();
    let mut ws = Box::new(Workspace::<N, R, F>::new());
    let mut e = Engine::new(model, &mut ws).unwrap();
    let cfg = PlanConfig::<N> {
        iters: 12,
        lr: 0.2,
        controlled: core::array::from_fn(|i| i == 4 || i == 5),
        lo: [-1.0; MAX_ACTION],
        hi: [1.0; MAX_ACTION],
        evaluate_last: true,
    };
    let mut goal = GoalL2::<N> {
        goal: core::array::from_fn(|i| [i as f32 * 0.5 + 0.3, 0.4]),
        mask: core::array::from_fn(|i| i == 4 || i == 5),
        horizon: H,
        running: 0.1,
    };
    let mut long = Box::new(Planner::<N, R, T>::new(g.dims()));
    let mut short = Box::new(Planner::<N, R, H>::new(g.dims()));
    assert_eq!(long.set_horizon(H), H);
    assert_eq!(long.set_horizon(0), 1, "at least one step");
    assert_eq!(long.set_horizon(T + 3), T, "at most the capacity");
    long.set_horizon(H);
    let tail = [0.25, -0.5, 0.0, 0.0];
    for t in H..T {
        long.plan_mut()[t][4] = tail;
    }
    let a = long.optimize(&mut e, &mut (), &g, &mut goal, &cfg).unwrap();
    let b = short
        .optimize(&mut e, &mut (), &g, &mut goal, &cfg)
        .unwrap();
    assert_eq!(a.best_cost.to_bits(), b.best_cost.to_bits());
    assert_eq!(a.initial_cost.to_bits(), b.initial_cost.to_bits());
    for t in 0..H {
        assert_eq!(long.plan()[t], short.plan()[t], "step {t}");
        assert_eq!(long.trajectory()[t], short.trajectory()[t], "step {t}");
    }
    for t in H..T {
        assert_eq!(long.plan()[t][4], tail, "step {t} beyond the horizon moved");
        assert_eq!(long.plan_grad()[t], [[0.0; MAX_ACTION]; N]);
    }
}

/// Without `evaluate_last` a call keeps the plan its last Adam step made, whatever it
/// costs, and does one rollout of the horizon less than with it; the steps before are the
/// same bits. With it, a last step that overshoots is undone.
#[test]
fn the_last_step_unevaluated_keeps_its_plan_for_one_rollout_less() {
    const H: usize = 4;
    let (blob, g) = rope_like(ModelKind::PropNet, 4);
    let model = blob.model().unwrap();
    let mut ws = Box::new(Workspace::<N, R, F>::new());
    let mut e = Engine::new(model, &mut ws).unwrap();
    let mut goal = GoalL2::<N> {
        goal: core::array::from_fn(|i| [i as f32 * 0.5 + 0.3, 0.4]),
        mask: core::array::from_fn(|i| i == 4 || i == 5),
        horizon: H,
        running: 0.1,
    };
    // From a plan that 30 small steps improved: a large step from there overshoots.
    let mut warm = Box::new(Planner::<N, R, H>::new(g.dims()));
    let settle = PlanConfig::<N> {
        iters: 30,
        lr: 0.2,
        controlled: core::array::from_fn(|i| i == 4 || i == 5),
        lo: [-10.0; MAX_ACTION],
        hi: [10.0; MAX_ACTION],
        evaluate_last: true,
    };
    warm.optimize(&mut e, &mut (), &g, &mut goal, &settle)
        .unwrap();
    let mut overshoots = 0;
    // Steps from small to ones that overshoot (the actions within ±10).
    for lr in [0.2, 5.0, 50.0, 500.0] {
        let checked = PlanConfig::<N> {
            iters: 3,
            lr,
            controlled: core::array::from_fn(|i| i == 4 || i == 5),
            lo: [-10.0; MAX_ACTION],
            hi: [10.0; MAX_ACTION],
            evaluate_last: true,
        };
        let unchecked = PlanConfig {
            evaluate_last: false,
            ..checked.clone()
        };
        let (mut p, mut q) = (warm.clone(), warm.clone());
        let w0 = e.work();
        let a = p
            .optimize(&mut e, &mut (), &g, &mut goal, &checked)
            .unwrap();
        let w1 = e.work();
        let b = q
            .optimize(&mut e, &mut (), &g, &mut goal, &unchecked)
            .unwrap();
        let w2 = e.work();
        assert_eq!(a.initial_cost.to_bits(), b.initial_cost.to_bits());
        assert_eq!(a.iters, b.iters);
        // The unchecked call's plan, evaluated: the checked call's last step.
        let mut last = Box::new(Planner::<N, R, H>::new(g.dims()));
        *last.plan_mut() = *q.plan();
        let last_cost = last.cost(&mut e, &mut (), &g, &mut goal).unwrap();
        let w3 = e.work();
        eprintln!(
            "lr {lr}: initial {} best {} last {last_cost}",
            a.initial_cost, a.best_cost
        );
        if last_cost < b.best_cost {
            // The checked call kept it: the same plan, and its cost is the best.
            assert_eq!(p.plan(), q.plan(), "lr {lr}");
            assert_eq!(a.best_cost.to_bits(), last_cost.to_bits(), "lr {lr}");
        } else {
            // It went back to the best evaluated plan; the unchecked call did not.
            overshoots += 1;
            assert_ne!(p.plan(), q.plan(), "lr {lr}");
            assert_eq!(a.best_cost.to_bits(), b.best_cost.to_bits(), "lr {lr}");
            let mut best = Box::new(Planner::<N, R, H>::new(g.dims()));
            *best.plan_mut() = *p.plan();
            let kept = best.cost(&mut e, &mut (), &g, &mut goal).unwrap();
            assert_eq!(kept.to_bits(), a.best_cost.to_bits(), "lr {lr}");
        }
        // One forward rollout of H steps less (a lone cost call's work), the same backward.
        let rollout = w3.forward_macs - w2.forward_macs;
        assert!(rollout > 0);
        assert_eq!(
            (w1.forward_macs - w0.forward_macs) - (w2.forward_macs - w1.forward_macs),
            rollout,
            "lr {lr}"
        );
        assert_eq!(
            w1.backward_macs - w0.backward_macs,
            w2.backward_macs - w1.backward_macs
        );
    }
    assert!(
        overshoots > 0,
        "no learning rate made the last step overshoot"
    );
}

/// An adaptation step: `adapt_attributes` or `adapt_attribute_scale` with their rates.
type AdaptStep = dyn Fn(
    &mut Engine<'_, '_, N, R, F>,
    &mut Graph<N, R>,
    &[[f32; MAX_STATE]],
    &[[bool; MAX_ATTR]; N],
    &mut GraphGrad<N, R>,
) -> propnet_core::Result<propnet_core::control::AdaptReport>;

/// Runs `steps` steps of a plant (the model with the true attributes) under random actions
/// while `adapt` corrects an estimate that starts with every object's third attribute (a
/// radius) 15 % too large. Returns the prediction errors of the first and last step and
/// the estimate's radii divided by the true ones.
fn adapt_from_bias(adapt: &AdaptStep, steps: usize) -> (f32, f32, Vec<f32>) {
    let (blob, truth) = rope_like(ModelKind::PropNet, 5);
    let model = blob.model().unwrap();
    let mut ws = Box::new(Workspace::<N, R, F>::new());
    let mut e = Engine::new(model, &mut ws).unwrap();
    let mut grad = Box::new(GraphGrad::<N, R>::new());
    let mut est = truth.clone();
    for i in 0..est.n_objects() {
        let mut a = est.attr(i).unwrap().to_vec();
        a[2] *= 1.15;
        est.set_attr(i, &a).unwrap();
    }
    let mut mask = [[false; MAX_ATTR]; N];
    for m in mask.iter_mut() {
        m[2] = true;
    }
    let mut plant = truth.clone();
    let mut first = None;
    let mut last = 0.0;
    let mut rng = Rng::new(9);
    for _ in 0..steps {
        let act: Vec<[f32; 2]> = (0..plant.n_objects())
            .map(|_| [rng.uniform_f32(-0.5, 0.5), rng.uniform_f32(-0.5, 0.5)])
            .collect();
        for (i, a) in act.iter().enumerate() {
            plant.set_action(i, a).unwrap();
        }
        // The estimate sees the plant's current state and action.
        for i in 0..plant.n_objects() {
            est.set_state(i, &plant.state(i).unwrap()[..4]).unwrap();
            est.set_action(i, &act[i]).unwrap();
        }
        e.step(&mut plant).unwrap();
        let observed = state_rows(&plant);
        let rep = adapt(&mut e, &mut est, &observed, &mask, &mut grad).unwrap();
        first.get_or_insert(rep.error);
        last = rep.error;
    }
    let ratios = (0..est.n_objects())
        .map(|i| est.attr(i).unwrap()[2] / truth.attr(i).unwrap()[2])
        .collect();
    (first.unwrap(), last, ratios)
}

#[test]
fn adaptation_recovers_perturbed_attributes() {
    let (first, last, ratios) = adapt_from_bias(
        &|e, g, o, m, grad| adapt_attributes(e, g, o, m, 20.0, 0.02, grad),
        60,
    );
    assert!(last < 0.2 * first, "prediction error {first} -> {last}");
    let dev = ratios.iter().map(|r| (r - 1.0).abs()).fold(0.0, f32::max);
    eprintln!("adaptation: prediction error {first:e} -> {last:e}; largest relative radius error {dev} (started at 0.15)");
}

/// A bias common to every object's radius: the shared factor moves every radius by the
/// same ratio, towards the truth.
#[test]
fn shared_scale_adaptation_recovers_a_common_bias() {
    let (first, last, ratios) = adapt_from_bias(
        &|e, g, o, m, grad| adapt_attribute_scale(e, g, o, m, SCALE_LR, 0.02, grad),
        60,
    );
    assert!(last < 0.2 * first, "prediction error {first} -> {last}");
    for r in &ratios {
        assert!((r - ratios[0]).abs() < 1e-5, "not one factor: {ratios:?}");
    }
    assert!(
        (ratios[0] - 1.0).abs() < 0.03,
        "radius / truth {}",
        ratios[0]
    );
    eprintln!(
        "shared adaptation: prediction error {first:e} -> {last:e}; radius / truth {}",
        ratios[0]
    );
}

/// The rate of the shared factor in [`shared_scale_adaptation_recovers_a_common_bias`].
const SCALE_LR: f32 = 20.0;

/// The states of `g`'s objects as rows of the width the core's observations take.
fn state_rows(g: &Graph<N, R>) -> Vec<[f32; MAX_STATE]> {
    (0..g.n_objects())
        .map(|i| {
            let mut r = [0f32; MAX_STATE];
            r[..4].copy_from_slice(&g.state(i).unwrap()[..4]);
            r
        })
        .collect()
}

/// A shared-factor step of 1 or more could make the attributes 0 or flip their sign: the
/// call is refused and the attributes stay as they were.
#[test]
fn shared_scale_adaptation_refuses_a_step_that_could_flip_the_sign() {
    let (blob, truth) = rope_like(ModelKind::PropNet, 5);
    let model = blob.model().unwrap();
    let mut ws = Box::new(Workspace::<N, R, F>::new());
    let mut e = Engine::new(model, &mut ws).unwrap();
    let mut grad = Box::new(GraphGrad::<N, R>::new());
    let mut g = truth.clone();
    let observed = state_rows(&truth);
    let mask = [[true; MAX_ATTR]; N];
    let err = adapt_attribute_scale(&mut e, &mut g, &observed, &mask, 1.0, 1.0, &mut grad);
    assert!(
        matches!(err, Err(propnet_core::Error::CallParameter { .. })),
        "{err:?}"
    );
    for i in 0..g.n_objects() {
        assert_eq!(g.attr(i), truth.attr(i), "the attributes changed on error");
    }
}

// ---------------------------------------------------------------------------------------
// Latent planning (partial observation)
// ---------------------------------------------------------------------------------------

use propnet_core::control::{Integral, LatentPlanConfig, LatentPlanner};

/// Latent width and history of `small_spec`'s partial-observation model.
const LZ: usize = 16;
const LH: usize = 3;
const LT: usize = 6;

fn latent_setup(
    seed: u64,
) -> (
    propnet_train::blobio::AlignedBlob,
    Box<LatentPlanner<LZ, LH, LT>>,
) {
    let spec = small_spec(ModelKind::PartialObs, Scene::Box, 2).unwrap();
    assert_eq!((spec.latent_width(), spec.history as usize), (LZ, LH));
    let blob = encode(&spec, &random_weights(&spec, seed)).unwrap();
    let mut p = Box::new(LatentPlanner::<LZ, LH, LT>::new());
    let mut rng = Rng::new(seed + 1);
    for k in 0..LH {
        let z: Vec<f32> = (0..LZ).map(|_| rng.uniform_f32(-1.0, 1.0)).collect();
        p.push(&z, &[0.3 * k as f32, rng.uniform_f32(-1.0, 1.0)])
            .unwrap();
    }
    (blob, p)
}

fn latent_cfg(terminal: usize) -> LatentPlanConfig {
    let mut controlled = [false; MAX_ACTION];
    controlled[1] = true;
    let mut lo = [f32::NEG_INFINITY; MAX_ACTION];
    let mut hi = [f32::INFINITY; MAX_ACTION];
    lo[1] = -2.0;
    hi[1] = 2.0;
    LatentPlanConfig {
        iters: 40,
        lr: 0.1,
        controlled,
        lo,
        hi,
        integral: Some(Integral {
            pos: 0,
            vel: 1,
            dt: 0.5,
        }),
        terminal,
        running: 0.3,
        scan: 0,
    }
}

/// Back-propagation through the roller's predictions, chained through the integrated
/// action component, against central finite differences on every planned control.
#[test]
fn latent_bptt_matches_finite_differences() {
    let (blob, mut p) = latent_setup(4);
    let model = blob.model().unwrap();
    let mut ws = Box::new(Workspace::<N, R, F>::new());
    let mut e = Engine::new(model, &mut ws).unwrap();
    let cfg = latent_cfg(LT);
    let mut rng = Rng::new(9);
    for a in p.plan_mut().iter_mut() {
        a[1] = rng.uniform_f32(-1.0, 1.0);
    }
    let goal: [f32; LZ] = core::array::from_fn(|_| rng.uniform_f32(-0.5, 0.5));
    p.cost_and_grad(&mut e, &goal, &cfg).unwrap();
    let grad = *p.plan_grad();
    let largest = grad.iter().map(|a| a[1].abs()).fold(0f32, f32::max);
    assert!(largest > 0.0, "the plan has no gradient");
    let h = 1e-2f32;
    let mut worst = 0f32;
    // The last planned action enters no prediction up to the horizon: zero gradient.
    for j in 0..LT {
        let x = p.plan()[j][1];
        p.plan_mut()[j][1] = x + h;
        let cp = p.cost(&mut e, &goal, &cfg).unwrap();
        p.plan_mut()[j][1] = x - h;
        let cm = p.cost(&mut e, &goal, &cfg).unwrap();
        p.plan_mut()[j][1] = x;
        let fd = (cp - cm) / (2.0 * h);
        let err = (fd - grad[j][1]).abs() / largest;
        eprintln!(
            "control {j}: bptt {:.6e} fd {fd:.6e} (rel {err:.2e})",
            grad[j][1]
        );
        worst = worst.max(err);
    }
    assert_eq!(grad[LT - 1][1], 0.0, "the last action enters no prediction");
    assert!(
        worst < 1e-2,
        "latent BPTT differs from finite differences: {worst:e}"
    );
}

/// Latent shooting towards a reachable goal lowers the cost, keeps the controls within
/// their bounds and the integrated component equal to the running sum, keeps the best plan,
/// and refuses bad calls without changing anything.
#[test]
fn latent_shooting_lowers_the_cost_within_bounds() {
    let (blob, mut p) = latent_setup(6);
    let model = blob.model().unwrap();
    let mut ws = Box::new(Workspace::<N, R, F>::new());
    let mut e = Engine::new(model, &mut ws).unwrap();
    let terminal = 4;
    // Only the terminal prediction counts, so the goal is reachable with cost 0.
    let cfg = LatentPlanConfig {
        running: 0.0,
        ..latent_cfg(terminal)
    };
    // A reachable goal: the prediction under a random plan.
    let mut rng = Rng::new(2);
    for a in p.plan_mut().iter_mut() {
        a[1] = rng.uniform_f32(-1.5, 1.5);
    }
    p.cost(&mut e, &[0.0; LZ], &cfg).unwrap();
    let goal = p.predicted()[terminal - 1];
    for a in p.plan_mut().iter_mut() {
        a[1] = 0.0;
    }
    let rep = p.optimize(&mut e, &goal, &cfg).unwrap();
    eprintln!("latent shooting: {} -> {}", rep.initial_cost, rep.best_cost);
    assert!(
        rep.best_cost < 0.5 * rep.initial_cost,
        "cost {} -> {}",
        rep.initial_cost,
        rep.best_cost
    );
    let kept = p.cost(&mut e, &goal, &cfg).unwrap();
    assert_eq!(
        kept, rep.best_cost,
        "the plan kept is the best one evaluated"
    );
    let mut x = 0.3 * (LH - 1) as f32; // the last observed action's position component
    for a in p.plan() {
        assert!(
            (-2.0..=2.0).contains(&a[1]),
            "control {} out of bounds",
            a[1]
        );
        x += 0.5 * a[1];
        assert!((a[0] - x).abs() < 1e-5, "integrated {} vs {x}", a[0]);
    }
    // Bad calls: a terminal past the horizon, a non-finite goal or observation.
    let before = *p.plan();
    assert!(matches!(
        p.optimize(&mut e, &goal, &latent_cfg(LT + 1)),
        Err(propnet_core::Error::CallParameter { .. })
    ));
    let mut bad = goal;
    bad[3] = f32::NAN;
    assert!(p.optimize(&mut e, &bad, &cfg).is_err());
    assert!(p.push(&[f32::INFINITY; LZ], &[0.0, 0.0]).is_err());
    assert_eq!(*p.plan(), before);
    assert_eq!(
        p.cost(&mut e, &goal, &cfg).unwrap(),
        kept,
        "the window is unchanged"
    );
    // A fresh planner has no window yet: planning is refused.
    let mut fresh = Box::new(LatentPlanner::<LZ, LH, LT>::new());
    assert!(!fresh.ready());
    assert!(fresh.optimize(&mut e, &goal, &cfg).is_err());
}

/// The scan before Adam: from a plan that is no candidate, it moves to the constant plan
/// that reaches the goal (its cost the goal's own rollout's, 0 to the bit); a plan no
/// candidate beats is kept; a scan over an unbounded control is refused, the plan unchanged.
#[test]
fn latent_scan_starts_from_the_cheapest_constant_plan() {
    let (blob, mut p) = latent_setup(8);
    let model = blob.model().unwrap();
    let mut ws = Box::new(Workspace::<N, R, F>::new());
    let mut e = Engine::new(model, &mut ws).unwrap();
    let terminal = 4;
    let cfg = LatentPlanConfig {
        iters: 0,
        scan: 8,
        running: 0.0,
        ..latent_cfg(terminal)
    };
    // The goal: the prediction under a constant plan at `at`.
    let goal_of = |p: &mut LatentPlanner<LZ, LH, LT>, e: &mut Engine<'_, '_, N, R, F>, at: f32| {
        for a in p.plan_mut().iter_mut() {
            a[1] = at;
        }
        p.cost(e, &[0.0; LZ], &cfg).unwrap();
        p.predicted()[terminal - 1]
    };
    // Candidate 5 of 8 over [-2, 2]: -2 + 4 * 5.5 / 8.
    let target = 0.75f32;
    let goal = goal_of(&mut p, &mut e, target);
    let _ = goal_of(&mut p, &mut e, 0.1);
    let start = p.cost(&mut e, &goal, &cfg).unwrap();
    assert!(start > 0.0, "the start already reaches the goal");
    let rep = p.optimize(&mut e, &goal, &cfg).unwrap();
    assert_eq!(rep.best_cost, 0.0, "the scan missed the goal's plan");
    assert!(p.plan().iter().all(|a| a[1] == target), "{:?}", p.plan());
    // A plan that no candidate beats (the goal's own, between two candidates) is kept.
    let goal = goal_of(&mut p, &mut e, 0.5);
    let rep = p.optimize(&mut e, &goal, &cfg).unwrap();
    assert_eq!(rep.best_cost, 0.0);
    assert!(p.plan().iter().all(|a| a[1] == 0.5), "{:?}", p.plan());
    // Unbounded: refused before anything is evaluated.
    let _ = goal_of(&mut p, &mut e, 0.1);
    let before = *p.plan();
    let mut open = cfg.clone();
    open.hi[1] = f32::INFINITY;
    assert!(matches!(
        p.optimize(&mut e, &goal, &open),
        Err(propnet_core::Error::CallParameter { .. })
    ));
    assert_eq!(*p.plan(), before);
}

/// The last line of a report (its JSON), without the controllers' times per tick.
fn rope_numbers(report: &str) -> serde_json::Value {
    let mut v: serde_json::Value =
        serde_json::from_str(report.lines().last().expect("a JSON line")).expect("JSON");
    if let Some(o) = v.as_object_mut() {
        for c in o.values_mut() {
            if let Some(c) = c.as_object_mut() {
                c.remove("ms_per_tick");
            }
        }
    }
    v
}

#[test]
fn a_rope_control_run_resumes_from_its_episode_cache_with_the_same_table() {
    use propnet_train::control::{rope_report, RopeTask};
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    // The microcontroller configuration: the fastest MPC of a shipped model.
    let models = vec![("MCU".to_string(), root.join("models/rope-mcu.pnb"))];
    let task = RopeTask {
        episodes: 2,
        mpc: propnet_tasks::rope::MpcSettings::mcu(),
        graph: Some(propnet_train::scene::RopeGraph::Chain),
        conditions: vec!["normal".into(), "adapt".into()],
        ..RopeTask::default()
    };
    let dir = tempfile::tempdir().unwrap();
    let cache = dir.path().join("episodes.jsonl");
    let fresh = rope_report(&task, &models, true, None, None).unwrap();
    // The radii the MPC gave its model: the true ones under Normal; under Adapt, Bias's
    // x1.15 moved by the adaptation (PD has no model).
    let r = &rope_numbers(&fresh)["MCU"]["radius_error"];
    assert!(r["normal"].as_f64().unwrap() < 1e-6, "{r}");
    let adapt = r["adapt"].as_f64().unwrap();
    assert!(
        adapt.is_finite() && adapt != 0.0 && (adapt - 0.15).abs() > 1e-6,
        "{r}"
    );
    assert!(rope_numbers(&fresh)["PD"].get("radius_error").is_none());
    let first = rope_report(&task, &models, true, None, Some(&cache)).unwrap();
    assert_eq!(rope_numbers(&first), rope_numbers(&fresh));
    // PD and the MPC, 2 conditions of 2 episodes each.
    let lines = std::fs::read_to_string(&cache).unwrap();
    assert_eq!(lines.lines().count(), 8);
    // Everything cached: the same table, times included.
    let again = rope_report(&task, &models, true, None, Some(&cache)).unwrap();
    assert_eq!(again, first);
    // Killed after three episodes, in the middle of the fourth's line: the rest runs again.
    let mut cut: String = lines.lines().take(3).map(|l| format!("{l}\n")).collect();
    cut.push_str(&lines.lines().nth(3).unwrap()[..20]);
    std::fs::write(&cache, cut).unwrap();
    let resumed = rope_report(&task, &models, true, None, Some(&cache)).unwrap();
    assert_eq!(rope_numbers(&resumed), rope_numbers(&fresh));
    assert_eq!(std::fs::read_to_string(&cache).unwrap().lines().count(), 8);
    // Another task (seed) shares no episode with these.
    let other = RopeTask { seed: 7, ..task };
    let o = rope_report(&other, &models, true, None, Some(&cache)).unwrap();
    assert_ne!(rope_numbers(&o), rope_numbers(&fresh));
    assert_eq!(std::fs::read_to_string(&cache).unwrap().lines().count(), 16);
}

#[test]
fn box_mpc_episodes_become_a_dataset_of_the_pushes_the_planner_sent() {
    use propnet_tasks::boxes::{self, Protocol};
    use propnet_train::control::{box_mpc_dataset, box_report, BoxTask};
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let blob = root.join("models/box-propnet.pnb");
    let task = BoxTask {
        episodes: 2,
        mpc: boxes::MpcSettings {
            iters: 2,
            guess: -600.0,
            ..Default::default()
        },
        seed: 31,
        protocol: Protocol::Authors,
    };
    let (tensors, cds) = box_mpc_dataset(&task, &blob, false).unwrap();
    // The recorder leaves the controller as it is: the report's Chamfer distances.
    let report = box_report(&task, &[("PropNet".into(), blob.clone())], true, None).unwrap();
    let v: serde_json::Value = serde_json::from_str(report.lines().last().unwrap()).unwrap();
    let want: Vec<f64> = serde_json::from_value(v["PropNet"]["chamfer"].clone()).unwrap();
    assert_eq!(cds, want);
    // Written and read back in the `box_train` layout.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("mpc.safetensors");
    propnet_train::dataset::write_safetensors(&path, &tensors).unwrap();
    let d = propnet_train::train::partial::BoxRollouts::load(&path).unwrap();
    let nb = boxes::BoxParams::default().boxes;
    assert_eq!((d.b, d.t, d.n), (2, propnet_train::dataset::BOX_STEPS, nb));
    let p = boxes::BoxParams::default();
    for e in 0..2usize {
        let ep = boxes::episode_of(Protocol::Authors, 31, e as u64);
        let acts = &d.actions[e * d.t * 2..(e + 1) * d.t * 2];
        // The first step still, then the planner's pushes within the scene's range, and the
        // pusher's x integrated from them.
        assert_eq!(acts[1], 0.0);
        for k in 1..d.t {
            let (x0, x1, v) = (acts[2 * k - 2], acts[2 * k], acts[2 * k + 1]);
            assert!((p.xdot[0]..=p.xdot[1]).contains(&v), "{v}");
            assert_eq!(x1, x0 + v * p.dt);
        }
        // Not a constant push: the planner moved off its first guess.
        assert!(acts.chunks(2).skip(1).any(|a| a[1] != -600.0));
        // The first state is the episode's pile after its still step.
        let (mut s, _) = boxes::pile(ep.seed, ep.index);
        let still: Vec<f32> = s.step(0.0).into_iter().flatten().collect();
        assert_eq!(
            &d.states[e * d.t * nb * 6..(e * d.t + 1) * nb * 6],
            &still[..]
        );
        assert_eq!(acts[0], s.pusher_x);
        assert_eq!(ep.steps, propnet_train::dataset::BOX_STEPS + 1);
    }
    // Our protocol's episodes are shorter than a rollout: refused.
    let ours = BoxTask {
        protocol: Protocol::Ours,
        ..task
    };
    assert!(box_mpc_dataset(&ours, &blob, false).is_err());
}

/// The velocities a box controller sends over an episode, and its outcome.
fn box_pushes(
    ep: &propnet_tasks::boxes::Episode,
    ctl: &mut dyn propnet_tasks::boxes::BoxController,
) -> (Vec<f32>, f64) {
    struct Log<'c>(&'c mut dyn propnet_tasks::boxes::BoxController, Vec<f32>);
    impl propnet_tasks::boxes::BoxController for Log<'_> {
        fn act(
            &mut self,
            t: usize,
            states: &[[f32; 6]],
            vis: &[bool],
            action: [f32; 2],
        ) -> Result<f32, propnet_core::Error> {
            let v = self.0.act(t, states, vis, action)?;
            self.1.push(v);
            Ok(v)
        }
    }
    let mut log = Log(ctl, Vec::new());
    let out = propnet_tasks::boxes::run_episode(ep, &mut log).unwrap();
    (log.1, out.chamfer)
}

type Ws = Workspace<
    { propnet_tasks::boxes::N },
    { propnet_tasks::boxes::R },
    { propnet_tasks::boxes::F },
>;
type Lp = propnet_core::control::LatentPlanner<
    { propnet_tasks::boxes::Z },
    { propnet_tasks::boxes::H },
    { propnet_tasks::boxes::EPISODE },
>;
type Blob = propnet_train::blobio::AlignedBlob;

/// Memory for `k` box MPCs: a workspace and a planner each.
fn box_mems(k: usize) -> Vec<(Box<Ws>, Box<Lp>)> {
    (0..k)
        .map(|_| (Box::new(Ws::new()), Box::new(Lp::new())))
        .collect()
}

/// One box MPC per blob, each in its own memory of `mem`.
fn box_mpcs<'b, 'w>(
    blobs: &[&'b Blob],
    mem: &'w mut [(Box<Ws>, Box<Lp>)],
    goal: &[[f32; 6]],
    settings: &propnet_tasks::boxes::MpcSettings,
) -> Vec<propnet_tasks::boxes::BoxMpc<'b, 'w>> {
    blobs
        .iter()
        .zip(mem.iter_mut())
        .map(|(b, (ws, lp))| {
            propnet_tasks::boxes::BoxMpc::new(
                b.model().unwrap(),
                (&mut **ws, &mut **lp),
                goal,
                settings,
            )
            .unwrap()
        })
        .collect()
}

/// The ensemble MPC scores each candidate by the sum of its members' log costs: one model
/// taken twice plans exactly as that model's own MPC (doubling is exact, so the order of the
/// candidates is the same), two models plan otherwise than either alone, and an empty
/// ensemble or one with Adam steps is refused.
#[test]
fn box_ensemble_scores_candidates_by_every_member() {
    use propnet_tasks::boxes::{self, BoxEnsemble, MpcSettings, Protocol};
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let read = |f: &str| propnet_train::blobio::AlignedBlob::read(&root.join(f)).unwrap();
    let (pn, inn) = (read("models/box-propnet.pnb"), read("models/box-in.pnb"));
    let ep = boxes::episode_of(Protocol::Ours, 5, 0);
    let goal = ep.goal_visible();
    let settings = MpcSettings::default();
    let (p, i) = (&pn, &inn);
    let mut m1 = box_mems(1);
    let alone = box_pushes(
        &ep,
        &mut box_mpcs(&[p], &mut m1, &goal, &settings).pop().unwrap(),
    );
    let mut m2 = box_mems(2);
    let mut twice = box_mpcs(&[p, p], &mut m2, &goal, &settings);
    let same = box_pushes(&ep, &mut BoxEnsemble::new(&mut twice).unwrap());
    assert_eq!(same, alone);
    let mut m3 = box_mems(1);
    let in_alone = box_pushes(
        &ep,
        &mut box_mpcs(&[i], &mut m3, &goal, &settings).pop().unwrap(),
    );
    let mut m4 = box_mems(2);
    let mut both = box_mpcs(&[p, i], &mut m4, &goal, &settings);
    let mixed = box_pushes(&ep, &mut BoxEnsemble::new(&mut both).unwrap());
    assert!(mixed.0 != alone.0 && mixed.0 != in_alone.0);
    let range = boxes::BoxParams::default().xdot;
    assert!(mixed.0.iter().all(|v| (range[0]..=range[1]).contains(v)));
    assert!(BoxEnsemble::<{ boxes::EPISODE }>::new(&mut []).is_err());
    let adam = MpcSettings {
        iters: 2,
        ..MpcSettings::default()
    };
    let mut m5 = box_mems(1);
    let mut one = box_mpcs(&[p], &mut m5, &goal, &adam);
    assert!(BoxEnsemble::new(&mut one).is_err());
}

/// The push bias raises each scanned candidate's log cost by the bias times its velocity's
/// fraction of the range: a huge one sends the hardest candidate at every planned tick; a
/// model with bias b plans exactly as that model taken twice with bias 2b (the doubled score
/// is exactly twice the single one); members of different biases, a bias with Adam steps
/// and a non-finite bias are refused.
#[test]
fn box_push_bias_favours_harder_pushes() {
    use propnet_tasks::boxes::{self, BoxEnsemble, BoxMpc, MpcSettings, Protocol};
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let pn =
        propnet_train::blobio::AlignedBlob::read(&root.join("models/box-propnet.pnb")).unwrap();
    let ep = boxes::episode_of(Protocol::Ours, 5, 0);
    let goal = ep.goal_visible();
    let biased = |b: f32| MpcSettings {
        push_bias: b,
        ..MpcSettings::default()
    };
    let single = |b: f32| {
        let mut m = box_mems(1);
        box_pushes(
            &ep,
            &mut box_mpcs(&[&pn], &mut m, &goal, &biased(b)).pop().unwrap(),
        )
    };
    let p = boxes::BoxParams::default();
    let d = MpcSettings::default();
    let hardest = p.xdot[0] + 0.5 / d.scan as f32 * (p.xdot[1] - p.xdot[0]);
    let (pushes, _) = single(1e6);
    assert!(pushes.contains(&hardest), "{pushes:?}");
    assert!(
        pushes.iter().all(|v| *v == hardest || *v == d.guess),
        "{pushes:?}"
    );
    let plain = single(0.0);
    assert_ne!(plain.0, pushes);
    let mut m2 = box_mems(2);
    let mut twice = box_mpcs(&[&pn, &pn], &mut m2, &goal, &biased(1.0));
    let doubled = box_pushes(&ep, &mut BoxEnsemble::new(&mut twice).unwrap());
    assert_eq!(doubled, single(0.5));
    let mut m3 = box_mems(2);
    let mut mixed: Vec<_> = m3
        .iter_mut()
        .zip([0.0, 1.0])
        .map(|((ws, lp), b)| {
            BoxMpc::new(
                pn.model().unwrap(),
                (&mut **ws, &mut **lp),
                &goal,
                &biased(b),
            )
            .unwrap()
        })
        .collect();
    assert!(BoxEnsemble::new(&mut mixed).is_err());
    let mut m4 = box_mems(1);
    let (ws, lp) = &mut m4[0];
    for bad in [
        MpcSettings {
            iters: 2,
            ..biased(0.5)
        },
        biased(f32::NAN),
        biased(f32::INFINITY),
    ] {
        assert!(BoxMpc::new(pn.model().unwrap(), (&mut **ws, &mut **lp), &goal, &bad).is_err());
    }
}

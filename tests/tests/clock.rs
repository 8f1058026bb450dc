//! The fault bench's Cortex-M4F clock (`propnet_tasks::clock`) is calibrated on the cycles
//! recorded for the firmware (`results/firmware-cycles.json`, made by
//! `tests/examples/firmware_cycles.rs` from the firmware's execution under QEMU): the work
//! of the same four calls, counted here by the engine, gives back the constants of the cost
//! model by the fit its documentation describes, and each recorded figure within 3 %.

use propnet_core::control::{Planner, TargetHeight};
use propnet_core::{Engine, Work, Workspace};
use propnet_tasks::clock::{m4_cycles, A_BACK_MILLI, A_MILLI, B_BACK_MILLI, B_MILLI};
use propnet_train::blobio::AlignedBlob;
use serde_json::Value;
use std::path::Path;

/// The firmware's fixed inputs, the same file it builds from.
#[path = "../../propnet-firmware-sim/firmware/src/scenario.rs"]
mod scenario;

fn repo(rel: &str) -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(rel)
}

fn blob(name: &str) -> AlignedBlob {
    AlignedBlob::read(&repo(&format!("models/{name}"))).expect("a shipped model")
}

/// The work of the firmware bench's calls: one cradle step and the cradle's MPC tick (the
/// cost and gradient through 20 steps) for `cradle-mcu`, one rope step and one rope MPC tick
/// (one Adam iteration over 3 steps) for `rope-mcu`.
fn works() -> [(&'static str, &'static str, Work); 4] {
    let b = blob("cradle-mcu.pnb");
    let model = propnet_core::Model::from_blob(b.bytes()).unwrap();
    let mut ws = Box::new(Workspace::<10, 18, 16_384>::new());
    let mut e = Engine::new(model, &mut ws).unwrap();
    let mut g = scenario::cradle().unwrap();
    e.step(&mut g).unwrap();
    let cradle_step = e.work();
    let g0 = scenario::cradle().unwrap();
    let mut p = Box::new(Planner::<10, 18, 20>::new(g0.dims()));
    let mut obj = TargetHeight::new(4, 1, -100.0);
    p.cost_and_grad(&mut e, &mut (), &g0, &mut obj).unwrap();
    let cradle_tick = e.work().since(cradle_step);

    let b = blob("rope-mcu.pnb");
    let model = propnet_core::Model::from_blob(b.bytes()).unwrap();
    let mut ws = Box::new(Workspace::<
        { scenario::ROPE_N },
        { scenario::ROPE_R },
        { scenario::ROPE_F },
    >::new());
    let mut e = Engine::new(model, &mut ws).unwrap();
    let mut g = scenario::rope().unwrap();
    e.step(&mut g).unwrap();
    let rope_step = e.work();
    let g0 = scenario::rope().unwrap();
    let mut p = Box::new(Planner::<
        { scenario::ROPE_N },
        { scenario::ROPE_R },
        { scenario::ROPE_H },
    >::new(propnet_tasks::rope::DIMS));
    let mut goal = scenario::rope_goal();
    p.shift();
    p.optimize(&mut e, &mut (), &g0, &mut goal, &scenario::rope_plan(1))
        .unwrap();
    let rope_tick = e.work().since(rope_step);
    [
        ("cradle-mcu.pnb", "step_cycles", cradle_step),
        ("rope-mcu.pnb", "step_cycles", rope_step),
        ("cradle-mcu.pnb", "mpc_tick_cycles", cradle_tick),
        ("rope-mcu.pnb", "mpc_tick_cycles", rope_tick),
    ]
}

#[test]
fn the_m4_clock_is_fitted_to_the_recorded_firmware_cycles() {
    let text = std::fs::read_to_string(repo("results/firmware-cycles.json")).unwrap();
    let rec: Value = serde_json::from_str(&text).unwrap();
    let cycles = |model: &str, key: &str| {
        rec["output"][model][key]
            .as_f64()
            .unwrap_or_else(|| panic!("results/firmware-cycles.json: {model} {key}"))
    };
    let w = works();
    let y: Vec<f64> = w.iter().map(|(m, k, _)| cycles(m, k)).collect();
    let f = |w: &Work| (w.forward_macs as f64, w.forward_outputs as f64);
    let bk = |w: &Work| (w.backward_macs as f64, w.backward_outputs as f64);
    // A and B from the two steps (forward only): a 2 x 2 solve.
    let ((m0, o0), (m1, o1)) = (f(&w[0].2), f(&w[1].2));
    let det = m0 * o1 - m1 * o0;
    let a = (y[0] * o1 - y[1] * o0) / det;
    let b = (m0 * y[1] - m1 * y[0]) / det;
    // A_BACK and B_BACK from what the two ticks leave after their forward work: a 2 x 2
    // solve on their backward work.
    let cost = |(m, o): (f64, f64)| a * m + b * o;
    let (r2, r3) = (y[2] - cost(f(&w[2].2)), y[3] - cost(f(&w[3].2)));
    let ((m2, o2), (m3, o3)) = (bk(&w[2].2), bk(&w[3].2));
    let det = m2 * o3 - m3 * o2;
    let ab = (r2 * o3 - r3 * o2) / det;
    let bb = (m2 * r3 - m3 * r2) / det;
    println!("fit: A {a:.4} B {b:.3} A_BACK {ab:.4} B_BACK {bb:.3}");
    for (name, fitted, constant) in [
        ("A_MILLI", a, A_MILLI),
        ("B_MILLI", b, B_MILLI),
        ("A_BACK_MILLI", ab, A_BACK_MILLI),
        ("B_BACK_MILLI", bb, B_BACK_MILLI),
    ] {
        let c = constant as f64 / 1000.0;
        assert!(
            (c - fitted).abs() <= 0.005 * fitted.abs(),
            "{name} = {constant}: the fit gives {:.0}",
            fitted * 1000.0
        );
    }
    for ((model, key, work), recorded) in w.iter().zip(&y) {
        let est = m4_cycles(*work) as f64;
        println!("{model} {key}: recorded {recorded:.0}, estimated {est:.0}");
        assert!(
            (est - recorded).abs() <= 0.03 * recorded,
            "{model} {key}: recorded {recorded:.0} cycles, the clock estimates {est:.0}"
        );
    }
}

/// Outside the fit: the published-size cradle model's step. Its cycles were not recorded, but
/// a Cortex-M4 takes at least one cycle per instruction, and its instructions were
/// (`results/firmware-counts.json`).
#[test]
fn the_m4_clock_charges_the_published_cradle_step_at_least_its_instructions() {
    let text = std::fs::read_to_string(repo("results/firmware-counts.json")).unwrap();
    let rec: Value = serde_json::from_str(&text).unwrap();
    let instructions = rec["output"]["cradle-propnet.pnb"]["instructions_per_step"]
        .as_f64()
        .expect("results/firmware-counts.json: cradle-propnet.pnb instructions_per_step");
    let b = blob("cradle-propnet.pnb");
    let model = propnet_core::Model::from_blob(b.bytes()).unwrap();
    let mut ws = Box::new(Workspace::<10, 18, 16_384>::new());
    let mut e = Engine::new(model, &mut ws).unwrap();
    let mut g = scenario::cradle().unwrap();
    e.step(&mut g).unwrap();
    let est = m4_cycles(e.work()) as f64;
    println!("cradle-propnet.pnb step: {instructions:.0} instructions, estimated {est:.0} cycles");
    assert!(
        est >= instructions,
        "estimated {est:.0} cycles for {instructions:.0} instructions"
    );
}

/// The engine counts each pass: a forward step adds the model's multiply-adds once, a
/// backward pass adds them to the backward work and, for the forward pass it recomputes,
/// to the forward work; for the PropNet and the Interaction Network.
#[test]
fn the_engine_counts_the_work_of_each_pass() {
    use propnet_core::GraphGrad;
    for name in ["cradle-mcu.pnb", "cradle-in.pnb"] {
        let b = blob(name);
        let model = propnet_core::Model::from_blob(b.bytes()).unwrap();
        let mut ws = Box::new(Workspace::<10, 18, 65_536>::new());
        let mut e = Engine::new(model.clone(), &mut ws).unwrap();
        let g = scenario::cradle().unwrap();
        let macs = model.multiply_adds(g.n_objects(), g.n_relations()) as u64;
        assert_eq!(e.work(), Work::default());
        e.predict(&g).unwrap();
        let one = e.work();
        assert_eq!(one.forward_macs, macs, "{name}");
        assert!(one.forward_outputs > 0, "{name}");
        assert_eq!((one.backward_macs, one.backward_outputs), (0, 0), "{name}");
        let mut grad = Box::new(GraphGrad::<10, 18>::new());
        let dnext = [[1.0f32; propnet_core::graph::MAX_STATE]; 10];
        e.step_vjp(&g, &dnext, &mut grad).unwrap();
        let two = e.work().since(one);
        assert_eq!(two.forward_macs, macs, "{name}");
        assert_eq!(two.backward_macs, macs, "{name}");
        assert_eq!(two.forward_outputs, one.forward_outputs, "{name}");
        assert_eq!(two.backward_outputs, one.forward_outputs, "{name}");
        // A refused call does no work.
        let before = e.work();
        let mut bad = g.clone();
        bad.set_state(0, &[f32::NAN, 0.0, 0.0, 0.0]).unwrap();
        assert!(e.predict(&bad).is_err());
        assert_eq!(e.work(), before, "{name}");
    }
}

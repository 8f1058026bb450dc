//! The firmware build (Cortex-M4F, QEMU netduinoplus2) gives bit-identical results to the
//! host for the same blob and inputs, and its instruction counts are measured repeatably.
//! Needs `qemu-system-arm` and the `thumbv7em-none-eabihf` target (`.ci/run` installs both);
//! without them the test fails loudly unless `PROPNET_ALLOW_NO_QEMU=1`.

use propnet_core::{Engine, Graph, GraphDims, ModelKind, Workspace};
use propnet_train::blobio::{encode, write_atomic};
use propnet_train::scene::Scene;
use propnet_train::synth::{core_dims, published_spec, random_weights, unit_norm};
use std::path::Path;
use std::process::Command;

const STEPS: usize = 3;

/// The same graph as propnet-firmware-sim/firmware/src/main.rs builds.
fn cradle_graph() -> Graph<10, 18> {
    let mut g: Graph<10, 18> = Graph::new(GraphDims {
        attr: 2,
        state: 4,
        action: 0,
        rel_attr: 1,
    })
    .unwrap();
    for k in 0..10 {
        let x = -100.0 + 50.0 * (k % 5) as f32;
        let (y, attr) = if k < 5 {
            (-125.0, [1.0, 0.0])
        } else {
            (125.0, [0.0, 1.0])
        };
        let s = if k == 0 {
            [-252.30104, -73.25336, 0.0, 0.0]
        } else {
            [x, y, 0.0, 0.0]
        };
        g.add_object(&s, &attr, &[]).unwrap();
    }
    for k in 0..5 {
        g.add_relation(k, k + 5, &[0.0]).unwrap();
        g.add_relation(k + 5, k, &[0.0]).unwrap();
    }
    for k in 0..4 {
        g.add_relation(k, k + 1, &[0.0]).unwrap();
        g.add_relation(k + 1, k, &[0.0]).unwrap();
    }
    g
}

fn host_states(blob: &[u8]) -> Vec<[u32; 4]> {
    let model = propnet_core::Model::from_blob(blob).unwrap();
    let mut ws = Box::new(Workspace::<10, 18, 16_384>::new());
    let mut e = Engine::new(model, &mut ws).unwrap();
    let mut g = cradle_graph();
    for _ in 0..STEPS {
        e.step(&mut g).unwrap();
    }
    (0..10)
        .map(|i| {
            let s = g.state(i).unwrap();
            [
                s[0].to_bits(),
                s[1].to_bits(),
                s[2].to_bits(),
                s[3].to_bits(),
            ]
        })
        .collect()
}

fn tool_missing(what: &str) -> bool {
    let msg = format!(
        "\n!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!\n\
         !! firmware test: {what} NOT AVAILABLE; the MCU parity check cannot run.\n\
         !! Install qemu-system-arm and `rustup target add thumbv7em-none-eabihf`.\n\
         !!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!\n"
    );
    if std::env::var("PROPNET_ALLOW_NO_QEMU").as_deref() == Ok("1") {
        eprintln!("{msg}!! PROPNET_ALLOW_NO_QEMU=1: NOT RUN (not passed).");
        true
    } else {
        panic!("{msg}");
    }
}

/// The MPC tick the firmware runs, on the host: cost and d cost / d state of ball 0.
fn host_mpc(blob: &[u8]) -> Option<[u32; 5]> {
    use propnet_core::control::{Planner, TargetHeight};
    let model = propnet_core::Model::from_blob(blob).unwrap();
    if model.grad_arena_floats(10, 18) > 16_384 {
        return None;
    }
    let mut ws = Box::new(Workspace::<10, 18, 16_384>::new());
    let mut e = Engine::new(model, &mut ws).unwrap();
    let g0 = cradle_graph();
    let mut p = Box::new(Planner::<10, 18, 20>::new(g0.dims()));
    let mut obj = TargetHeight::new(4, 1, -100.0);
    let c = p.cost_and_grad(&mut e, &mut (), &g0, &mut obj).unwrap();
    let d = p.initial_state_grad()[0];
    Some([
        c.to_bits(),
        d[0].to_bits(),
        d[1].to_bits(),
        d[2].to_bits(),
        d[3].to_bits(),
    ])
}

/// Builds and runs the firmware with `blob` embedded; its standard output, or None when the
/// tools are missing (and allowed to be).
fn run_firmware(blob: &[u8]) -> Option<String> {
    if Command::new("qemu-system-arm")
        .arg("--version")
        .output()
        .is_err()
        && tool_missing("qemu-system-arm")
    {
        return None;
    }
    let fw = Path::new(env!("CARGO_MANIFEST_DIR")).join("../propnet-firmware-sim/firmware");
    write_atomic(&fw.join("blob/model.pnb"), blob).unwrap();
    let out = Command::new("cargo")
        .args(["run", "--release", "-q"])
        .current_dir(&fw)
        .env("PROPNET_FW_STEPS", STEPS.to_string())
        .env_remove("RUSTFLAGS")
        .env_remove("CARGO_TARGET_DIR")
        .output()
        .expect("cargo runs");
    let stdout = String::from_utf8_lossy(&out.stdout).to_string();
    let stderr = String::from_utf8_lossy(&out.stderr);
    if !out.status.success() {
        if stderr.contains("thumbv7em-none-eabihf")
            && stderr.contains("target may not be installed")
            && tool_missing("the thumbv7em target")
        {
            return None;
        }
        panic!("firmware run failed ({}):\n{stdout}\n{stderr}", out.status);
    }
    Some(stdout)
}

fn hex_fields(line: &str, skip: usize) -> Vec<u32> {
    line.split_whitespace()
        .skip(skip)
        .map(|h| u32::from_str_radix(h, 16).unwrap())
        .collect()
}

/// Runs the firmware on `blob` and checks its rollout (and MPC tick, when it fits) against
/// the host bit for bit.
fn check(name: &str, blob: &[u8]) {
    let Some(stdout) = run_firmware(blob) else {
        return;
    };
    let fw_states: Vec<Vec<u32>> = stdout
        .lines()
        .filter(|l| l.starts_with("state "))
        .map(|l| hex_fields(l, 2))
        .collect();
    let host = host_states(blob);
    assert_eq!(fw_states.len(), 10, "{name}: firmware printed:\n{stdout}");
    for (i, (a, b)) in fw_states.iter().zip(&host).enumerate() {
        assert_eq!(
            &a[..],
            &b[..],
            "{name} object {i}: firmware {a:08x?} host {b:08x?}"
        );
    }
    let fw_mpc = stdout
        .lines()
        .find(|l| {
            l.starts_with("mpc ") && !l.starts_with("mpc horizon") && !l.starts_with("mpc skipped")
        })
        .map(|l| hex_fields(l, 2));
    match (host_mpc(blob), fw_mpc) {
        (Some(h), Some(f)) => assert_eq!(
            &f[..],
            &h[..],
            "{name}: MPC tick firmware {f:08x?} host {h:08x?}"
        ),
        (None, None) => {}
        (h, f) => {
            panic!("{name}: MPC tick ran on one side only: host {h:?} firmware {f:?}\n{stdout}")
        }
    }
    eprintln!("{name}:\n{stdout}");
}

#[test]
fn firmware_matches_host_bit_for_bit() {
    // The published cradle size with random weights (flash and instruction counts at the
    // paper's size), then the shipped microcontroller-size cradle model.
    let spec = published_spec(
        ModelKind::PropNet,
        Scene::Cradle,
        3,
        unit_norm(core_dims(Scene::Cradle)),
    )
    .unwrap();
    let blob = encode(&spec, &random_weights(&spec, 7)).unwrap();
    check("published size, random weights", blob.bytes());
    let mcu = Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/cradle-mcu.pnb");
    let mcu =
        propnet_train::blobio::AlignedBlob::read(&mcu).expect("models/cradle-mcu.pnb is shipped");
    check("models/cradle-mcu.pnb", mcu.bytes());
}

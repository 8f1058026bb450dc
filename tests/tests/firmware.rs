//! The firmware build (Cortex-M4F, QEMU netduinoplus2) gives bit-identical results to the
//! host for the same blob and inputs, and its instruction counts are measured repeatably.
//! Needs `qemu-system-arm` and the `thumbv7em-none-eabihf` target (`.ci/run` installs both);
//! without them the test is skipped with a banner, and fails under `PROPNET_REQUIRE_ALL=1`.

use propnet_core::{Engine, Workspace};
use propnet_firmware_sim::qemu::LoopTask;
use propnet_tests::{program_answers, program_runs, rust_target_installed, skip};
use propnet_train::blobio::write_atomic;
use std::path::Path;
use std::process::Command;

const STEPS: usize = 3;

/// The firmware's fixed inputs, the same file it builds from.
#[path = "../../propnet-firmware-sim/firmware/src/scenario.rs"]
mod scenario;

/// Which of the firmware's tasks a build runs (`PROPNET_FW_TASK`).
#[derive(Clone, Copy, Debug, PartialEq)]
enum Task {
    Cradle,
    /// The chain-graph rope and its MPC tick with this many Adam iterations.
    Rope(usize),
}

fn bits(g_state: &[f32]) -> [u32; 4] {
    [
        g_state[0].to_bits(),
        g_state[1].to_bits(),
        g_state[2].to_bits(),
        g_state[3].to_bits(),
    ]
}

fn host_states(blob: &[u8], task: Task) -> Vec<[u32; 4]> {
    let model = propnet_core::Model::from_blob(blob).unwrap();
    match task {
        Task::Cradle => {
            let mut ws = Box::new(Workspace::<10, 18, 16_384>::new());
            let mut e = Engine::new(model, &mut ws).unwrap();
            let mut g = scenario::cradle().unwrap();
            for _ in 0..STEPS {
                e.step(&mut g).unwrap();
            }
            (0..10).map(|i| bits(g.state(i).unwrap())).collect()
        }
        Task::Rope(_) => {
            let mut ws = rope_workspace();
            let mut e = Engine::new(model, &mut ws).unwrap();
            let mut g = scenario::rope().unwrap();
            for _ in 0..STEPS {
                e.step(&mut g).unwrap();
            }
            (0..scenario::ROPE_N)
                .map(|i| bits(g.state(i).unwrap()))
                .collect()
        }
    }
}

use scenario::ROPE_F;

/// The rope task's workspace, as the firmware's `static`.
fn rope_workspace() -> Box<Workspace<{ scenario::ROPE_N }, { scenario::ROPE_R }, ROPE_F>> {
    Box::new(Workspace::new())
}

/// The MPC tick the firmware runs, on the host: for the cradle the cost and d cost / d state
/// of ball 0, for the rope the best cost and the first impulses of the two free-end masses.
fn host_mpc(blob: &[u8], task: Task) -> Option<[u32; 5]> {
    use propnet_core::control::{Planner, TargetHeight};
    let model = propnet_core::Model::from_blob(blob).unwrap();
    match task {
        Task::Cradle => {
            if model.grad_arena_floats(10, 18) > 16_384 {
                return None;
            }
            let mut ws = Box::new(Workspace::<10, 18, 16_384>::new());
            let mut e = Engine::new(model, &mut ws).unwrap();
            let g0 = scenario::cradle().unwrap();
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
        Task::Rope(iters) => {
            if model.grad_arena_floats(scenario::ROPE_N, scenario::ROPE_R) > ROPE_F {
                return None;
            }
            let mut ws = rope_workspace();
            let mut e = Engine::new(model, &mut ws).unwrap();
            let g0 = scenario::rope().unwrap();
            let mut p = Box::new(Planner::<
                { scenario::ROPE_N },
                { scenario::ROPE_R },
                { scenario::ROPE_H },
            >::new(propnet_tasks::rope::DIMS));
            let mut goal = scenario::rope_goal();
            p.shift();
            let rep = p
                .optimize(&mut e, &mut (), &g0, &mut goal, &scenario::rope_plan(iters))
                .unwrap();
            let a = p.first_action();
            let (i, j) = (scenario::ROPE_M - 2, scenario::ROPE_M - 1);
            Some([
                rep.best_cost.to_bits(),
                a[i][0].to_bits(),
                a[i][1].to_bits(),
                a[j][0].to_bits(),
                a[j][1].to_bits(),
            ])
        }
    }
}

/// Whether QEMU and the thumbv7em target are here; if not, [`skip`] says what is missing.
fn firmware_tools() -> bool {
    let missing: Vec<&str> = [
        (!program_answers("qemu-system-arm")).then_some("qemu-system-arm"),
        (!program_runs("flip-link")).then_some("flip-link (the firmware's linker)"),
        (!rust_target_installed("thumbv7em-none-eabihf"))
            .then_some("the thumbv7em-none-eabihf target"),
    ]
    .into_iter()
    .flatten()
    .collect();
    if missing.is_empty() {
        return true;
    }
    skip(
        "firmware test (the Cortex-M4F build under QEMU against the host, bit for bit)",
        &missing.join(" and "),
        "`apt-get install qemu-system-arm`, `rustup target add thumbv7em-none-eabihf` and `cargo install flip-link`",
    );
    false
}

/// Builds and runs the firmware with `blob` embedded; its standard output.
fn run_firmware(blob: &[u8], task: Task) -> String {
    let fw = Path::new(env!("CARGO_MANIFEST_DIR")).join("../propnet-firmware-sim/firmware");
    let file = tempfile::NamedTempFile::new().unwrap();
    write_atomic(file.path(), blob).unwrap();
    let out = Command::new("cargo")
        .args(["run", "--release", "-q"])
        .current_dir(&fw)
        .env("PROPNET_FW_BLOB", file.path())
        .env("PROPNET_FW_STEPS", STEPS.to_string())
        .env(
            "PROPNET_FW_TASK",
            if task == Task::Cradle {
                "cradle"
            } else {
                "rope"
            },
        )
        .env(
            "PROPNET_FW_ITERS",
            match task {
                Task::Rope(k) => k.to_string(),
                Task::Cradle => "1".into(),
            },
        )
        .env_remove("RUSTFLAGS")
        .env_remove("CARGO_TARGET_DIR")
        .output()
        .expect("cargo runs");
    let stdout = String::from_utf8_lossy(&out.stdout).to_string();
    let stderr = String::from_utf8_lossy(&out.stderr);
    if !out.status.success() {
        panic!("firmware run failed ({}):\n{stdout}\n{stderr}", out.status);
    }
    stdout
}

fn hex_fields(line: &str, skip: usize) -> Vec<u32> {
    line.split_whitespace()
        .skip(skip)
        .map(|h| u32::from_str_radix(h, 16).unwrap())
        .collect()
}

/// Runs the firmware on `blob` and checks its rollout (and MPC tick, when it fits) against
/// the host bit for bit.
fn check(name: &str, blob: &[u8], task: Task) {
    let stdout = run_firmware(blob, task);
    let fw_states: Vec<Vec<u32>> = stdout
        .lines()
        .filter(|l| l.starts_with("state "))
        .map(|l| hex_fields(l, 2))
        .collect();
    let host = host_states(blob, task);
    assert_eq!(
        fw_states.len(),
        host.len(),
        "{name}: firmware printed:\n{stdout}"
    );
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
    match (host_mpc(blob, task), fw_mpc) {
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
    if !firmware_tools() {
        return;
    }
    // The shipped models: the published-size cradle PropNet (flash and instruction counts at
    // the paper's size), the microcontroller-size cradle model, then the rope model below.
    let shipped = |name: &str| {
        let path = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../models")
            .join(name);
        propnet_train::blobio::AlignedBlob::read(&path)
            .unwrap_or_else(|e| panic!("models/{name} is shipped: {e}"))
    };
    let published = shipped("cradle-propnet.pnb");
    check("models/cradle-propnet.pnb", published.bytes(), Task::Cradle);
    let mcu = shipped("cradle-mcu.pnb");
    check("models/cradle-mcu.pnb", mcu.bytes(), Task::Cradle);
    // The shipped chain-graph rope model: its rollout, and the rope MPC's tick with one and
    // with two Adam iterations.
    let rope = shipped("rope-mcu.pnb");
    check(
        "models/rope-mcu.pnb, 1 iteration",
        rope.bytes(),
        Task::Rope(1),
    );
    check(
        "models/rope-mcu.pnb, 2 iterations",
        rope.bytes(),
        Task::Rope(2),
    );
}

#[test]
fn the_firmware_in_the_loop_gives_the_host_controllers_commands() {
    use propnet_firmware_sim::firmware::{run, Budget, Faults};
    use propnet_tasks::rope::{episode, MpcSettings, EPISODE};
    if !firmware_tools() {
        return;
    }
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/rope-mcu.pnb");
    let elf =
        propnet_firmware_sim::qemu::build(&path, LoopTask::Rope).expect("the loop firmware builds");
    let blob = propnet_firmware_sim::read_flash(&path).expect("models/rope-mcu.pnb is shipped");
    let ep = episode(15, 2019, 0);
    // The real budget, 20 ms at 168 MHz: the M4 clock's charge for the rope-mcu tick fits
    // it, so every tick with a reading plans and the MPC's commands are compared.
    let budget = propnet_tasks::clock::TICK_CYCLES;
    let faults = Faults::typical();
    let linked = run(
        blob,
        &ep,
        MpcSettings::mcu(),
        &faults,
        Budget::Cycles(budget),
        Some(&elf),
    )
    .unwrap();
    let link = linked.link.clone().expect("the firmware was in the loop");
    assert_eq!(link.first_mismatch, None, "{link:?}");
    assert_eq!(link.ticks, EPISODE);
    // Every planning tick was timed by the firmware (on the host's M4 clock reading: the
    // same work counted on both targets); only injected ticks overran; the instructions fit
    // the 50 Hz tick.
    assert_eq!(
        link.timed,
        linked.counts[0] + linked.counts[5],
        "{linked:?}"
    );
    // (An injected tick without a usable reading does not plan, so is not an overrun.)
    let injected = faults.overrun_ticks.len();
    assert!((1..=injected).contains(&linked.counts[5]), "{linked:?}");
    assert!(
        linked.counts[0] > EPISODE / 2,
        "most ticks plan in 20 ms: {linked:?}"
    );
    assert!(
        link.instructions.0 > 0 && link.instructions.2 < propnet_tasks::clock::TICK_CYCLES,
        "{link:?}"
    );
    // The host alone, on the same readings and clock, ends where the firmware's commands took
    // the rope.
    let alone = run(
        blob,
        &ep,
        MpcSettings::mcu(),
        &faults,
        Budget::Cycles(budget),
        None,
    )
    .unwrap();
    assert_eq!(alone.metric.to_bits(), linked.metric.to_bits());
    assert_eq!(alone.counts, linked.counts);
    eprintln!("firmware in the loop: {link:?}, goal MSE {}", linked.metric);
}

#[test]
fn the_cradle_firmware_in_the_loop_gives_the_host_planners_commands() {
    use propnet_firmware_sim::firmware::{run_cradle, Budget, CradleEpisode, Faults};
    if !firmware_tools() {
        return;
    }
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/cradle-mcu.pnb");
    let elf = propnet_firmware_sim::qemu::build(&path, LoopTask::Cradle)
        .expect("the cradle loop firmware builds");
    let blob = propnet_firmware_sim::read_flash(&path).expect("models/cradle-mcu.pnb is shipped");
    let ep = CradleEpisode {
        target: propnet_tasks::cradle::true_peak(30.0, propnet_tasks::cradle::HORIZON) as f32,
        start_deg: 45.0,
        lr: 0.1,
        release_after: 2,
        ticks: 6,
    };
    // One tick injected over the budget: the firmware's clock reads it as well.
    let faults = Faults {
        overrun_ticks: vec![1],
        ..Faults::typical_cradle()
    };
    let budget = propnet_tasks::clock::CRADLE_PLAN_CYCLES;
    let clock = Budget::Cycles(budget);
    let (linked, run) = run_cradle(blob, &ep, &faults, clock, true, Some(&elf)).unwrap();
    let link = linked.link.clone().expect("the firmware was in the loop");
    assert_eq!(link.first_mismatch, None, "{link:?}");
    assert!(run.released_deg.is_some(), "{linked:?}");
    assert_eq!(link.ticks, linked.counts.iter().sum::<usize>());
    assert_eq!(linked.counts[5], 1, "the injected overrun: {linked:?}");
    assert_eq!(
        link.timed,
        linked.counts[0] + linked.counts[5],
        "{linked:?}"
    );
    assert!(
        link.instructions.0 > 0 && link.instructions.2 < budget,
        "{link:?}"
    );
    // The host alone, on the same readings and its M4 clock (the planning ticks fit the
    // budget there too), releases where the firmware did, in the microcontroller
    // configuration and in the host's (every state kept).
    let alone = run_cradle(blob, &ep, &faults, clock, true, None).unwrap();
    assert_eq!(alone.0.metric.to_bits(), linked.metric.to_bits());
    assert_eq!(alone.0.counts, linked.counts);
    let host = run_cradle(blob, &ep, &faults, clock, false, None).unwrap();
    assert_eq!(host.0.metric.to_bits(), linked.metric.to_bits());
    assert_eq!(host.1.released_deg, run.released_deg);
    eprintln!(
        "cradle firmware in the loop: {link:?}, peak error^2 {}",
        linked.metric
    );
}

/// Nothing the loop firmwares' model load, controller binding and control tick reach can
/// panic: the call graph of each thumbv7em binary (rope, cradle), from those functions, has
/// no branch into a panic and no indirect call it cannot follow.
#[test]
fn the_control_tick_has_no_panic_path() {
    if !firmware_tools() {
        return;
    }
    if !program_runs("arm-none-eabi-objdump") {
        skip(
            "panic-path check (the loop firmware's disassembly)",
            "arm-none-eabi-objdump",
            "`apt-get install binutils-arm-none-eabi`",
        );
        return;
    }
    for (model, task) in [
        ("rope-mcu.pnb", LoopTask::Rope),
        ("cradle-mcu.pnb", LoopTask::Cradle),
    ] {
        let path = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../models")
            .join(model);
        let elf = propnet_firmware_sim::qemu::build(&path, task).expect("the loop firmware builds");
        let report =
            propnet_firmware_sim::panics::check_elf(&elf, task).expect("objdump reads the ELF");
        assert!(report.missing.is_empty(), "{task:?}: {report}");
        assert!(report.reachable > 10, "{task:?}: {report}");
        assert!(report.clean(), "{task:?}: {report}");
    }
}

//! Estimated Cortex-M4 cycles of the shipped microcontroller models: builds the bench
//! firmware (`propnet-firmware-sim/firmware`, 3 forward steps then one MPC tick) with each
//! blob embedded, runs it under QEMU with its execution log (`-d exec,nochain`), and weights
//! what the firmware's `steps` and `*_mpc_tick` functions executed by the Cortex-M4 TRM's
//! cycle counts ([`propnet_firmware_sim::cycles`] states the table and the assumptions).
//! Ends with one JSON line (for `propnet record`): per model, instructions and estimated
//! cycles per forward step and per MPC tick, cycles per instruction, the cycles of each
//! instruction class and of the functions of most cycles (a flat profile), against the real-time budgets at 168 MHz (a cradle step at dt = 1 ms:
//! 168,000 cycles; a rope tick at 50 Hz: 3,360,000).
//!
//! `firmware_cycles [BLOB...]` measures the given blobs instead (each a cradle model if its
//! file name starts with `cradle`, else a rope model; keyed by file name).
//!
//! `cargo run --release -p propnet-tests --example firmware_cycles` (needs `qemu-system-arm`,
//! `arm-none-eabi-objdump`, `rustup target add thumbv7em-none-eabihf` and `cargo install
//! flip-link`).

use propnet_firmware_sim::cycles::{estimate, exec_pcs};
use std::path::Path;
use std::process::Command;

/// (blob under models/, firmware task, its MPC tick's symbol, the real-time budget of a step
/// and of a tick in cycles where there is one: the cradle steps at dt = 1 ms, the rope is
/// controlled at 50 Hz).
#[allow(clippy::type_complexity)]
const CONFIGS: [(&str, &str, &str, (Option<u64>, Option<u64>)); 3] = [
    (
        "cradle-mcu.pnb",
        "cradle",
        "propnet_firmware::cradle_mpc_tick",
        (Some(168_000), None),
    ),
    (
        "cradle-mcu-l2.pnb",
        "cradle",
        "propnet_firmware::cradle_mpc_tick",
        (Some(168_000), None),
    ),
    (
        "rope-mcu.pnb",
        "rope",
        "propnet_firmware::rope_mpc_tick",
        (None, Some(3_360_000)),
    ),
];

/// `x` as a percentage of `budget`, if there is one.
fn share(x: u64, budget: Option<u64>) -> String {
    budget.map_or(String::new(), |b| {
        format!("; {:.1} % of {b}", 100.0 * x as f64 / b as f64)
    })
}

/// Forward steps of the bench.
const STEPS: u64 = 3;

/// Functions listed per profile.
const TOP: usize = 12;

fn main() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let fw = root.join("propnet-firmware-sim/firmware");
    let elf = fw.join("target/thumbv7em-none-eabihf/release/propnet-firmware");
    let log = std::env::temp_dir().join(format!("propnet-cycles-{}.log", std::process::id()));
    let mut json = serde_json::Map::new();
    // The firmware builds in its own directory: the given paths are made absolute.
    let given: Vec<std::path::PathBuf> = std::env::args()
        .skip(1)
        .map(|a| std::path::absolute(&a).unwrap_or_else(|_| a.into()))
        .collect();
    let runs: Vec<(String, std::path::PathBuf, usize)> = if given.is_empty() {
        CONFIGS
            .iter()
            .enumerate()
            .map(|(i, c)| (c.0.to_string(), root.join("models").join(c.0), i))
            .collect()
    } else {
        given
            .into_iter()
            .map(|p| {
                let name = p
                    .file_name()
                    .map_or(String::new(), |n| n.to_string_lossy().into());
                let i = if name.starts_with("cradle") { 0 } else { 2 };
                (name, p, i)
            })
            .collect()
    };
    for (file, blob, config) in runs {
        let (_, task, tick, (step_budget, tick_budget)) = CONFIGS[config];
        let file = file.as_str();
        let built = Command::new("cargo")
            .args(["build", "--release", "-q"])
            .current_dir(&fw)
            .env("PROPNET_FW_BLOB", &blob)
            .env("PROPNET_FW_TASK", task)
            .env("PROPNET_FW_STEPS", STEPS.to_string())
            .env("PROPNET_FW_ITERS", "1")
            .env_remove("RUSTFLAGS")
            .env_remove("CARGO_TARGET_DIR")
            .status()
            .expect("cargo runs");
        assert!(built.success(), "the bench firmware builds");
        let ran = propnet_firmware_sim::qemu::qemu_system()
            .args(["-d", "exec,nochain", "-D"])
            .arg(&log)
            .arg("-kernel")
            .arg(&elf)
            .output()
            .expect("qemu-system-arm runs");
        assert!(ran.status.success(), "the firmware ran");
        let dis = Command::new("arm-none-eabi-objdump")
            .args(["-d", "-C", "--no-show-raw-insn"])
            .arg(&elf)
            .output()
            .expect("arm-none-eabi-objdump runs");
        let dis = String::from_utf8_lossy(&dis.stdout);
        let text = std::fs::read_to_string(&log).expect("the QEMU log");
        let _ = std::fs::remove_file(&log);
        let pcs = exec_pcs(&text);
        let est = estimate(&dis, &pcs, &["propnet_firmware::steps", tick]);
        let (step, mpc) = (&est[0].1, &est[1].1);
        assert!(step.instructions > 0 && mpc.instructions > 0, "{est:?}");
        let per_step = step.cycles / STEPS;
        println!(
            "{file}: step {} instructions, {} cycles (CPI {:.2}{}); MPC tick {} instructions, {} cycles (CPI {:.2}{})",
            step.instructions / STEPS,
            per_step,
            step.cpi(),
            share(per_step, step_budget),
            mpc.instructions,
            mpc.cycles,
            mpc.cpi(),
            share(mpc.cycles, tick_budget),
        );
        // Where the cycles go: the functions of most cycles (a flat profile), per call.
        let top = |e: &propnet_firmware_sim::cycles::Estimate, calls: u64| {
            e.top_functions(TOP)
                .into_iter()
                .map(|(f, i, c)| serde_json::json!({"function": f, "instructions": i / calls, "cycles": c / calls}))
                .collect::<Vec<_>>()
        };
        for (what, e, calls) in [("step", step, STEPS), ("MPC tick", mpc, 1)] {
            println!("  {what}, most cycles:");
            for (f, i, c) in e.top_functions(TOP) {
                let pct = 100.0 * c as f64 / e.cycles.max(1) as f64;
                println!(
                    "    {:>9} cycles {:>9} instructions {pct:5.1} %  {f}",
                    c / calls,
                    i / calls
                );
            }
        }
        // Per call: the steps' mix is divided by their number.
        let mix = |e: &propnet_firmware_sim::cycles::Estimate, calls: u64| {
            e.mix
                .iter()
                .map(|(c, (i, cy))| {
                    let v = serde_json::json!({"instructions": i / calls, "cycles": cy / calls});
                    (format!("{c:?}"), v)
                })
                .collect::<serde_json::Map<_, _>>()
        };
        json.insert(
            file.into(),
            serde_json::json!({
                "task": task,
                "step_instructions": step.instructions / STEPS,
                "step_cycles": per_step,
                "step_cpi": step.cpi(),
                "step_budget_cycles": step_budget,
                "mpc_tick_instructions": mpc.instructions,
                "mpc_tick_cycles": mpc.cycles,
                "mpc_tick_cpi": mpc.cpi(),
                "mpc_tick_budget_cycles": tick_budget,
                "step_mix": mix(step, STEPS),
                "mpc_tick_mix": mix(mpc, 1),
                "step_functions": top(step, STEPS),
                "mpc_tick_functions": top(mpc, 1),
            }),
        );
    }
    println!("{}", serde_json::Value::Object(json));
}

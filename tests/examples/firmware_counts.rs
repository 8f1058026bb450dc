//! What the shipped models cost on the Cortex-M4F: builds the firmware
//! (`propnet-firmware-sim/firmware`) with each blob embedded, runs it under QEMU
//! (`-icount shift=0`), and ends with one JSON line (for `propnet record`): flash and static
//! RAM (`arm-none-eabi-size`), the stack high-water mark, instructions per forward step
//! ((3 steps − 1 step) / 2, SysTick calibrated against a loop of exactly 2,000,000
//! instructions in the same run), instructions per multiply-add and per MPC tick.
//!
//! `cargo run --release -p propnet-tests --example firmware_counts` (needs `qemu-system-arm`,
//! `arm-none-eabi-size`, `rustup target add thumbv7em-none-eabihf` and `cargo install flip-link`).

use std::path::Path;
use std::process::Command;

/// (blob under models/, firmware task, Adam iterations of the MPC tick, graph capacity).
const CONFIGS: [(&str, &str, usize, (usize, usize)); 4] = [
    ("cradle-propnet.pnb", "cradle", 1, (10, 18)),
    ("cradle-mcu.pnb", "cradle", 1, (10, 18)),
    ("cradle-mcu-l2.pnb", "cradle", 1, (10, 18)),
    ("rope-mcu.pnb", "rope", 1, (17, 84)),
];

fn run(fw: &Path, blob: &Path, task: &str, iters: usize, steps: usize) -> String {
    let out = Command::new("cargo")
        .args(["run", "--release", "-q"])
        .current_dir(fw)
        .env("PROPNET_FW_BLOB", blob)
        .env("PROPNET_FW_TASK", task)
        .env("PROPNET_FW_STEPS", steps.to_string())
        .env("PROPNET_FW_ITERS", iters.to_string())
        .env_remove("RUSTFLAGS")
        .env_remove("CARGO_TARGET_DIR")
        .output()
        .expect("cargo runs");
    assert!(
        out.status.success(),
        "firmware run failed: {}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).to_string()
}

/// The number after `key` on the line starting with `prefix`.
fn field(text: &str, prefix: &str, key: &str) -> Option<f64> {
    let line = text.lines().find(|l| l.starts_with(prefix))?;
    let mut words = line.split_whitespace();
    words.find(|w| *w == key)?;
    words.next()?.parse().ok()
}

fn main() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let fw = root.join("propnet-firmware-sim/firmware");
    let elf = fw.join("target/thumbv7em-none-eabihf/release/propnet-firmware");
    let mut json = serde_json::Map::new();
    for (file, task, iters, (n, r)) in CONFIGS {
        let blob = root.join("models").join(file);
        let bytes = std::fs::read(&blob).expect("a shipped blob");
        let macs = propnet_train::blobio::AlignedBlob::from_bytes(&bytes)
            .model()
            .expect("blob loads")
            .multiply_adds(n, r);
        let one = run(&fw, &blob, task, iters, 1);
        let three = run(&fw, &blob, task, iters, 3);
        let size = Command::new("arm-none-eabi-size")
            .arg(&elf)
            .output()
            .expect("arm-none-eabi-size runs");
        let size = String::from_utf8_lossy(&size.stdout).to_string();
        let sizes: Vec<u64> = size
            .lines()
            .nth(1)
            .map(|l| {
                l.split_whitespace()
                    .take(3)
                    .filter_map(|w| w.parse().ok())
                    .collect()
            })
            .unwrap_or_default();
        let per_instr = |text: &str| {
            let cal = field(text, "calibration", "systick").expect("calibration line");
            2_000_000.0 / cal
        };
        let t1 = field(&one, "steps", "systick").expect("steps line");
        let t3 = field(&three, "steps", "systick").expect("steps line");
        let step = (t3 - t1) / 2.0 * per_instr(&three);
        let mpc = field(&three, "mpc horizon", "systick").map(|m| m * per_instr(&three));
        let stack = field(&three, "stack", "high-water");
        eprintln!("{file}: {step:.0} instructions per step, MPC tick {mpc:?}");
        json.insert(
            file.to_string(),
            serde_json::json!({
                "task": task,
                "multiply_adds_per_step": macs,
                "instructions_per_step": step.round(),
                "instructions_per_multiply_add": step / macs as f64,
                "mpc_tick_instructions": mpc.map(f64::round),
                "mpc_adam_iterations": iters,
                "flash_text": sizes.first(),
                "data": sizes.get(1),
                "bss": sizes.get(2),
                "stack_high_water_bytes": stack,
            }),
        );
    }
    println!("{}", serde_json::Value::Object(json));
}

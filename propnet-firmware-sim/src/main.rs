//! `propnet-firmware-sim`: a closed-loop episode through the firmware-shaped controller
//! against the simulated plant, with faults; prints the task metric, per-tick compute
//! statistics and the faults seen.

use clap::Parser;
use propnet_firmware_sim::firmware::{self, Faults};
use propnet_firmware_sim::rope::{self, MpcSettings};
use std::path::PathBuf;
use std::process::ExitCode;

/// Tasks.
#[derive(Clone, Copy, clap::ValueEnum)]
enum Task {
    /// Rope: MPC on the two free-end masses towards a goal configuration.
    Rope,
    /// Newton's cradle (not implemented in the firmware loop yet).
    Cradle,
    /// Box pushing (not implemented yet).
    Box,
}

/// Fault profiles.
#[derive(Clone, Copy, clap::ValueEnum)]
enum Profile {
    /// Ideal sensor and actuator.
    None,
    /// Noise, quantisation, latency, drops, stale and NaN readings, overruns, saturation.
    Typical,
}

/// Runs the core the way firmware does against the simulated plant.
#[derive(Parser)]
#[command(version)]
struct Cli {
    /// Task.
    #[arg(long, value_enum, default_value = "rope")]
    task: Task,
    /// Weight blob (the simulated flash).
    #[arg(long, default_value = "models/rope-propnet.pnb")]
    model: PathBuf,
    /// Fault profile.
    #[arg(long, value_enum, default_value = "typical")]
    faults: Profile,
    /// Corrupt a byte of the blob before boot (the controller must refuse to start).
    #[arg(long)]
    corrupt_blob: bool,
    /// Episodes (rope of 15 masses, seed 2019).
    #[arg(long, default_value_t = 2)]
    episodes: usize,
    /// Adam iterations per tick.
    #[arg(long, default_value_t = 5)]
    iters: usize,
    /// Compute budget per tick in microseconds (host time; the MCU's is counted under QEMU).
    #[arg(long, default_value_t = 1_000_000)]
    budget_us: u64,
    /// Print one JSON object of the numbers as the last line.
    #[arg(long)]
    json: bool,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    if !matches!(cli.task, Task::Rope) {
        eprintln!("propnet-firmware-sim: only --task rope is implemented so far");
        return ExitCode::from(2);
    }
    let blob = match propnet_firmware_sim::read_flash(&cli.model) {
        Ok(b) => b,
        Err(e) => {
            eprintln!("propnet-firmware-sim: {}: {e}", cli.model.display());
            return ExitCode::FAILURE;
        }
    };
    let mut faults = match cli.faults {
        Profile::None => Faults::none(),
        Profile::Typical => Faults::typical(),
    };
    faults.corrupt_blob = cli.corrupt_blob;
    let settings = MpcSettings {
        iters: cli.iters,
        ..Default::default()
    };
    println!(
        "rope firmware loop: {} (flash {} bytes), {} Hz, MPC horizon {}, {} Adam iterations per tick, budget {} us; static memory {} bytes",
        cli.model.display(),
        blob.len(),
        (1.0 / 0.02) as u32,
        rope::HORIZON,
        cli.iters,
        cli.budget_us,
        rope::RopeMpc::memory_bytes()
    );
    println!("faults: {faults:?}");
    println!("\n| episode | goal MSE | tick us min / mean / max | normal | dropped | stale | NaN/Inf | plan failed | overrun | NaN out | saturated |");
    println!("|---|---|---|---|---|---|---|---|---|---|---|");
    let mut js = Vec::new();
    for e in 0..cli.episodes {
        let ep = rope::episode(15, 2019, e as u64);
        match firmware::run(blob, &ep, settings.clone(), &faults, cli.budget_us) {
            Ok(r) => {
                let c = r.counts;
                println!(
                    "| {e} | {:.2} | {} / {:.0} / {} | {} | {} | {} | {} | {} | {} | {} | {} |",
                    r.goal_mse,
                    r.tick_us.0,
                    r.tick_us.1,
                    r.tick_us.2,
                    c[0],
                    c[1],
                    c[2],
                    c[3],
                    c[4],
                    c[5],
                    c[6],
                    r.saturated
                );
                if r.emitted_non_finite {
                    eprintln!("propnet-firmware-sim: a non-finite command was emitted");
                    return ExitCode::FAILURE;
                }
                js.push(serde_json::json!({
                    "goal_mse": r.goal_mse, "tick_us_mean": r.tick_us.1, "tick_us_max": r.tick_us.2,
                    "counts": c, "saturated": r.saturated,
                }));
            }
            Err(err) => {
                println!("boot refused: {err}");
                if cli.json {
                    println!("{}", serde_json::json!({ "boot_refused": err.to_string() }));
                }
                return ExitCode::from(3);
            }
        }
    }
    if cli.json {
        println!("{}", serde_json::json!({ "task": "rope", "episodes": js }));
    }
    ExitCode::SUCCESS
}

//! `propnet-firmware-sim`: a closed-loop episode through the firmware-shaped controller
//! against the simulated plant, with faults; prints the task metric, per-tick compute
//! statistics and the faults seen.

use clap::Parser;
use propnet_firmware_sim::boxes;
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
    /// Box pushing: latent MPC on the pusher's velocity towards a goal pile.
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
    /// Weight blob (the simulated flash); default: the task's shipped PropNet
    /// (`models/rope-propnet.pnb`, `models/box-propnet.pnb`).
    #[arg(long)]
    model: Option<PathBuf>,
    /// Fault profile.
    #[arg(long, value_enum, default_value = "typical")]
    faults: Profile,
    /// Corrupt a byte of the blob before boot (the controller must refuse to start).
    #[arg(long)]
    corrupt_blob: bool,
    /// Episodes (seed 2019; rope of 15 masses).
    #[arg(long, default_value_t = 2)]
    episodes: usize,
    /// Adam iterations per tick (default: rope 5, box 20).
    #[arg(long)]
    iters: Option<usize>,
    /// Compute budget per tick in microseconds (host time; the MCU's is counted under QEMU).
    #[arg(long, default_value_t = 1_000_000)]
    budget_us: u64,
    /// Print one JSON object of the numbers as the last line.
    #[arg(long)]
    json: bool,
}

/// One episode's report, or the boot refusal.
type Outcome = Result<firmware::Report, propnet_firmware_sim::propnet_core::Error>;

fn main() -> ExitCode {
    let cli = Cli::parse();
    if matches!(cli.task, Task::Cradle) {
        eprintln!("propnet-firmware-sim: --task cradle is not implemented in the firmware loop yet (rope, box)");
        return ExitCode::from(2);
    }
    let is_box = matches!(cli.task, Task::Box);
    let model = cli.model.clone().unwrap_or_else(|| {
        PathBuf::from(if is_box {
            "models/box-propnet.pnb"
        } else {
            "models/rope-propnet.pnb"
        })
    });
    let blob = match propnet_firmware_sim::read_flash(&model) {
        Ok(b) => b,
        Err(e) => {
            eprintln!("propnet-firmware-sim: {}: {e}", model.display());
            return ExitCode::FAILURE;
        }
    };
    let mut faults = match (cli.faults, is_box) {
        (Profile::None, _) => Faults::none(),
        (Profile::Typical, false) => Faults::typical(),
        (Profile::Typical, true) => Faults::typical_box(),
    };
    faults.corrupt_blob = cli.corrupt_blob;
    let (task, metric, episode): (&str, &str, Box<dyn Fn(usize) -> Outcome>) = if is_box {
        let settings = boxes::MpcSettings {
            iters: cli.iters.unwrap_or(20),
            ..Default::default()
        };
        println!(
            "box firmware loop: {} (flash {} bytes), {} Hz, latent MPC to the episode's end ({} steps), {} Adam iterations per tick, budget {} us; static memory {} bytes",
            model.display(),
            blob.len(),
            (1.0 / 0.02) as u32,
            boxes::EPISODE,
            settings.iters,
            cli.budget_us,
            boxes::BoxMpc::memory_bytes()
        );
        let (f, b) = (faults.clone(), cli.budget_us);
        (
            "box",
            "Chamfer",
            Box::new(move |e| {
                firmware::run_box(blob, &boxes::episode(2019, e as u64), &settings, &f, b)
            }),
        )
    } else {
        let settings = MpcSettings {
            iters: cli.iters.unwrap_or(5),
            ..Default::default()
        };
        println!(
            "rope firmware loop: {} (flash {} bytes), {} Hz, MPC horizon {}, {} Adam iterations per tick, budget {} us; static memory {} bytes",
            model.display(),
            blob.len(),
            (1.0 / 0.02) as u32,
            rope::HORIZON,
            settings.iters,
            cli.budget_us,
            rope::RopeMpc::memory_bytes()
        );
        let (f, b) = (faults.clone(), cli.budget_us);
        (
            "rope",
            "goal MSE",
            Box::new(move |e| {
                firmware::run(
                    blob,
                    &rope::episode(15, 2019, e as u64),
                    settings.clone(),
                    &f,
                    b,
                )
            }),
        )
    };
    println!("faults: {faults:?}");
    println!("\n| episode | {metric} | tick us min / mean / max | normal | dropped | stale | NaN/Inf | plan failed | overrun | NaN out | saturated |");
    println!("|---|---|---|---|---|---|---|---|---|---|---|");
    let mut js = Vec::new();
    for e in 0..cli.episodes {
        match episode(e) {
            Ok(r) => {
                let c = r.counts;
                println!(
                    "| {e} | {:.2} | {} / {:.0} / {} | {} | {} | {} | {} | {} | {} | {} | {} |",
                    r.metric,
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
                    "metric": r.metric, "tick_us_mean": r.tick_us.1, "tick_us_max": r.tick_us.2,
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
        println!(
            "{}",
            serde_json::json!({ "task": task, "metric": metric, "episodes": js })
        );
    }
    ExitCode::SUCCESS
}

//! `propnet-firmware-sim`: a closed-loop episode through the firmware-shaped controller
//! against the simulated plant, with faults; prints the task metric, per-tick compute
//! statistics and the faults seen.

use clap::Parser;
use propnet_firmware_sim::firmware::{self, Budget, Faults};
use propnet_firmware_sim::qemu::LoopTask;
use propnet_tasks::rope::{self, MpcSettings};
use propnet_tasks::RopeGraph;
use propnet_tasks::{boxes, clock, cradle, outln};
use std::path::PathBuf;
use std::process::ExitCode;

/// Tasks.
#[derive(Clone, Copy, clap::ValueEnum)]
enum Task {
    /// Rope: MPC on the two free-end masses towards a goal configuration.
    Rope,
    /// Newton's cradle: plan the release angle for a target height, then release.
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
    /// (`models/{rope,cradle,box}-propnet.pnb`).
    #[arg(long)]
    model: Option<PathBuf>,
    /// Fault profile.
    #[arg(long, value_enum, default_value = "typical")]
    faults: Profile,
    /// Corrupt a byte of the blob before boot (the controller must refuse to start).
    #[arg(long)]
    corrupt_blob: bool,
    /// Episodes (rope of 15 masses).
    #[arg(long, default_value_t = 2)]
    episodes: usize,
    /// Seed of the episodes: initial states, goals and cradle targets are drawn per episode
    /// from it (the fault pattern has its own fixed seed). The reported figures use 2019;
    /// tune settings on another.
    #[arg(long, default_value_t = 2019)]
    seed: u64,
    /// Adam learning rate of the plan (default: rope 5, rope `--mcu` 40, box 30 on the
    /// pusher velocity, cradle 0.1 rad on the release angle). Must be finite and positive.
    #[arg(long)]
    lr: Option<f32>,
    /// Adam iterations per tick (default: rope 5, box 0: `boxes::MpcSettings`' scan alone);
    /// cradle: planning ticks before release (one Adam step each; default 50).
    #[arg(long)]
    iters: Option<usize>,
    /// The microcontroller configuration. Rope: `MpcSettings::mcu` (chain graph, horizon 3,
    /// one Adam iteration per tick, its plan unevaluated) with `models/rope-mcu.pnb` by
    /// default; overrides --rope-graph, --horizon and --last-unevaluated. Cradle: `McuCradlePolicy` (the rollout in checkpoints)
    /// with `models/cradle-mcu.pnb` by default.
    #[arg(long)]
    mcu: bool,
    /// Rope: the relations of the model's graph (`full`, or `chain` for a model trained
    /// with `--rope-graph chain`); default: the layout the blob records (`full` if it
    /// records none). A layout the blob contradicts is refused at boot.
    #[arg(long)]
    rope_graph: Option<RopeGraph>,
    /// Rope: the MPC's horizon, 10 or 3 (the microcontroller configuration).
    #[arg(long, default_value_t = rope::HORIZON)]
    horizon: usize,
    /// Rope: keep each tick's last Adam step without evaluating it (one rollout fewer per
    /// tick; `--mcu` always does).
    #[arg(long)]
    last_unevaluated: bool,
    /// The clock that judges a tick's overrun: `m4`, the Cortex-M4F's cycles for the work the
    /// tick's model passes did (`propnet_tasks::clock`: the same on every host), against
    /// --budget-cycles; or `host`, the host's time against --budget-us. With --qemu the
    /// firmware's own clock judges (instructions, against --budget-cycles).
    #[arg(long, value_enum, default_value = "m4")]
    clock: ClockKind,
    /// With --clock m4 or --qemu: the tick budget in cycles (default: rope and box
    /// 3,360,000, 20 ms at 168 MHz; cradle 1,680,000,000, 10 s at 168 MHz: the cradle plans
    /// while it holds the ball).
    #[arg(long, alias = "budget-instructions")]
    budget_cycles: Option<u64>,
    /// With --clock host: the tick budget in microseconds of host time.
    #[arg(long, default_value_t = 5_000_000)]
    budget_us: u64,
    /// With --mcu (rope or cradle): run the controller inside the Cortex-M4F firmware under
    /// QEMU as well (built from `firmware/` with the model embedded); its commands drive the
    /// plant, the host's copy must give the same bits at every tick, and each tick's
    /// instructions are reported.
    #[arg(long)]
    qemu: bool,
    /// With --mcu (rope or cradle): instead of running episodes, build the closed-loop
    /// firmware and check that nothing its model load and control tick reach can panic (the
    /// call graph of its disassembly, `arm-none-eabi-objdump`); exit status 1 if something
    /// can.
    #[arg(long)]
    panic_path: bool,
    /// Print one JSON object of the numbers as the last line.
    #[arg(long)]
    json: bool,
}

/// The clocks of `--clock`.
#[derive(Clone, Copy, clap::ValueEnum)]
enum ClockKind {
    /// The Cortex-M4F's cycles for the tick's work.
    M4,
    /// The host's time.
    Host,
}

/// Ticks the cradle loop may spend beyond its planning budget (missed readings).
const CRADLE_SPARE_TICKS: usize = 20;

/// One episode's report, or the boot refusal.
type Outcome = Result<firmware::Report, propnet_firmware_sim::SimError>;

fn main() -> ExitCode {
    let cli = Cli::parse();
    if let Some(lr) = cli.lr {
        if !(lr.is_finite() && lr > 0.0) {
            eprintln!("propnet-firmware-sim: --lr {lr}: must be finite and positive");
            return ExitCode::from(2);
        }
    }
    let loop_task = match cli.task {
        Task::Rope => LoopTask::Rope,
        Task::Cradle => LoopTask::Cradle,
        Task::Box => LoopTask::Rope,
    };
    if cli.mcu && matches!(cli.task, Task::Box) {
        eprintln!("propnet-firmware-sim: --mcu is for --task rope or --task cradle");
        return ExitCode::from(2);
    }
    if (cli.qemu || cli.panic_path) && !cli.mcu {
        eprintln!("propnet-firmware-sim: --qemu and --panic-path are for the microcontroller configurations: --task rope --mcu or --task cradle --mcu");
        return ExitCode::from(2);
    }
    let seed = cli.seed;
    let is_box = matches!(cli.task, Task::Box);
    let is_cradle = matches!(cli.task, Task::Cradle);
    let model = cli.model.clone().unwrap_or_else(|| {
        PathBuf::from(match cli.task {
            Task::Box => "models/box-propnet.pnb",
            Task::Cradle if cli.mcu => "models/cradle-mcu.pnb",
            Task::Cradle => "models/cradle-propnet.pnb",
            Task::Rope if cli.mcu => "models/rope-mcu.pnb",
            Task::Rope => "models/rope-propnet.pnb",
        })
    });
    if cli.panic_path {
        let report = propnet_firmware_sim::qemu::build(&model, loop_task)
            .and_then(|elf| propnet_firmware_sim::panics::check_elf(&elf, loop_task));
        return match report {
            Ok(r) => {
                outln!("{r}");
                if cli.json {
                    outln!(
                        "{}",
                        serde_json::json!({
                            "reachable_functions": r.reachable,
                            "panic_branches": r.sites.len(),
                            "indirect_calls": r.indirect.len(),
                            "missing_roots": r.missing,
                        })
                    );
                }
                if r.clean() {
                    ExitCode::SUCCESS
                } else {
                    ExitCode::FAILURE
                }
            }
            Err(e) => {
                eprintln!("propnet-firmware-sim: {e}");
                ExitCode::FAILURE
            }
        };
    }
    let blob = match propnet_firmware_sim::read_flash(&model) {
        Ok(b) => b,
        Err(e) => {
            eprintln!("propnet-firmware-sim: {}: {e}", model.display());
            return ExitCode::FAILURE;
        }
    };
    let mut faults = match (cli.faults, cli.task) {
        (Profile::None, _) => Faults::none(),
        (Profile::Typical, Task::Rope) => Faults::typical(),
        (Profile::Typical, Task::Cradle) => Faults::typical_cradle(),
        (Profile::Typical, Task::Box) => Faults::typical_box(),
    };
    faults.corrupt_blob = cli.corrupt_blob;
    let budget_cycles = cli.budget_cycles.unwrap_or(if is_cradle {
        clock::CRADLE_PLAN_CYCLES
    } else {
        clock::TICK_CYCLES
    });
    let budget = match (cli.clock, cli.qemu) {
        (ClockKind::Host, true) => {
            eprintln!("propnet-firmware-sim: --qemu runs on the firmware's clock: --clock m4");
            return ExitCode::from(2);
        }
        (ClockKind::Host, false) => Budget::HostMicros(cli.budget_us),
        (ClockKind::M4, _) => Budget::Cycles(budget_cycles),
    };
    let clock_text = match budget {
        Budget::HostMicros(us) => format!("budget {us} us of host time per tick"),
        Budget::Cycles(c) => format!(
            "budget {c} Cortex-M4F cycles per tick ({} ms at {} MHz; the cycles of each tick's model work)",
            c as f64 * 1e3 / clock::M4_HZ as f64,
            clock::M4_HZ / 1_000_000
        ),
    };
    let elf = if cli.qemu {
        match propnet_firmware_sim::qemu::build(&model, loop_task) {
            Ok(elf) => {
                outln!(
                    "firmware in the loop: {} under QEMU (netduinoplus2, -icount shift=0), budget {budget_cycles} cycles per tick on its M4 clock",
                    elf.display(),
                );
                Some(elf)
            }
            Err(e) => {
                eprintln!("propnet-firmware-sim: {e}");
                return ExitCode::FAILURE;
            }
        }
    } else {
        None
    };
    let (task, metric, episode): (&str, &str, Box<dyn Fn(usize) -> Outcome>) = if is_cradle {
        let iters = cli.iters.unwrap_or(50);
        let lr = cli.lr.unwrap_or(0.1);
        let memory = if cli.mcu {
            cradle::McuAnglePlanner::memory_bytes()
        } else {
            <cradle::AnglePlanner>::memory_bytes()
        };
        let rollout = if cli.mcu {
            format!(
                "{}-step rollout ({} checkpoints of {} steps)",
                cradle::HORIZON,
                cradle::MCU_CHECKPOINTS,
                cradle::MCU_SEGMENT
            )
        } else {
            format!("{}-step rollout", cradle::HORIZON)
        };
        outln!(
            "cradle firmware loop: {} (flash {} bytes), one Adam step (lr {lr} rad) on the release angle per tick through a {rollout}, release after {} planning ticks (at most {} ticks), start 45 deg, {clock_text}, seed {seed}; static memory {memory} bytes",
            model.display(),
            blob.len(),
            iters,
            iters + CRADLE_SPARE_TICKS,
        );
        let (f, mcu) = (faults.clone(), cli.mcu);
        (
            "cradle",
            "peak error^2",
            Box::new(move |e| {
                // The host task's targets: the peak of a true angle U(15, 75), seeded per episode.
                let true_deg = propnet_tasks::Rng::for_rollout(seed, e as u64).uniform(15.0, 75.0);
                let target = cradle::true_peak(true_deg, cradle::HORIZON) as f32;
                let ep = firmware::CradleEpisode {
                    target,
                    start_deg: 45.0,
                    lr,
                    release_after: iters,
                    ticks: iters + CRADLE_SPARE_TICKS,
                };
                let (r, run) = firmware::run_cradle(blob, &ep, &f, budget, mcu, elf.as_deref())?;
                outln!(
                    "episode {e}: true angle {true_deg:.2} deg, target {target:.2}; {} -> peak {:.2}",
                    run.released_deg.map_or(
                        "never released (no release tick had a usable reading within its budget)"
                            .to_string(),
                        |d| format!("released at {d:.2} deg")
                    ),
                    run.peak
                );
                Ok(r)
            }),
        )
    } else if is_box {
        let d = boxes::MpcSettings::default();
        let settings = boxes::MpcSettings {
            iters: cli.iters.unwrap_or(d.iters),
            lr: cli.lr.unwrap_or(d.lr),
            ..d
        };
        outln!(
            "box firmware loop: {} (flash {} bytes), {} Hz, latent MPC to the episode's end ({} steps), a scan of {} constant velocities then {} Adam iterations per tick (lr {}), {clock_text}, seed {seed}; static memory {} bytes",
            model.display(),
            blob.len(),
            (1.0 / 0.02) as u32,
            boxes::EPISODE,
            settings.scan,
            settings.iters,
            settings.lr,
            <boxes::BoxMpc>::memory_bytes()
        );
        let (f, b) = (faults.clone(), budget);
        (
            "box",
            "Chamfer",
            Box::new(move |e| {
                Ok(firmware::run_box(
                    blob,
                    &boxes::episode(seed, e as u64),
                    &settings,
                    &f,
                    b,
                )?)
            }),
        )
    } else {
        let settings = if cli.mcu {
            MpcSettings {
                iters: cli.iters.unwrap_or(1),
                lr: cli.lr.unwrap_or(rope::MCU_LR),
                ..MpcSettings::mcu()
            }
        } else {
            // The blob's own layout unless --rope-graph names one; a blob that does not
            // parse is refused at boot below, with its error.
            let graph = propnet_tasks::propnet_core::Model::from_blob(blob)
                .map_or(Ok(cli.rope_graph.unwrap_or_default()), |m| {
                    rope::graph_for(&m, cli.rope_graph)
                });
            let graph = match graph {
                Ok(g) => g,
                Err(e) => {
                    eprintln!("propnet-firmware-sim: {}: {e}", model.display());
                    return ExitCode::from(2);
                }
            };
            MpcSettings {
                iters: cli.iters.unwrap_or(5),
                lr: cli.lr.unwrap_or(MpcSettings::default().lr),
                graph,
                horizon: cli.horizon,
                evaluate_last: !cli.last_unevaluated,
                ..Default::default()
            }
        };
        let Some(memory) = rope::mpc_memory_bytes(settings.horizon) else {
            eprintln!(
                "propnet-firmware-sim: --horizon {}: must be {} or {}",
                settings.horizon,
                rope::HORIZON,
                rope::MCU_HORIZON
            );
            return ExitCode::from(2);
        };
        outln!(
            "rope firmware loop: {} (flash {} bytes, {} graph), {} Hz, MPC horizon {}, {} Adam iterations per tick (lr {}), {clock_text}, seed {seed}; static memory {} bytes",
            model.display(),
            blob.len(),
            settings.graph,
            (1.0 / 0.02) as u32,
            settings.horizon,
            settings.iters,
            settings.lr,
            memory
        );
        let f = faults.clone();
        (
            "rope",
            "goal MSE",
            Box::new(move |e| {
                firmware::run(
                    blob,
                    &rope::episode(15, seed, e as u64),
                    settings.clone(),
                    &f,
                    budget,
                    elf.as_deref(),
                )
            }),
        )
    };
    outln!("faults: {faults:?}");
    outln!("\n| episode | {metric} | M4 cycles per tick min / mean / max | host us per tick min / mean / max | normal | dropped | stale | NaN/Inf | plan failed | overrun | NaN out | saturated |");
    outln!("|---|---|---|---|---|---|---|---|---|---|---|---|");
    let mut js = Vec::new();
    let mut mismatch = false;
    for e in 0..cli.episodes {
        match episode(e) {
            Ok(r) => {
                let c = r.counts;
                outln!(
                    "| {e} | {:.2} | {} / {:.0} / {} | {} / {:.0} / {} | {} | {} | {} | {} | {} | {} | {} | {} |",
                    r.metric,
                    r.tick_cycles.0,
                    r.tick_cycles.1,
                    r.tick_cycles.2,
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
                let mut j = serde_json::json!({
                    "metric": r.metric, "tick_us_mean": r.tick_us.1, "tick_us_max": r.tick_us.2,
                    "tick_cycles_mean": r.tick_cycles.1, "tick_cycles_max": r.tick_cycles.2,
                    "counts": c, "saturated": r.saturated,
                });
                if let Some(l) = &r.link {
                    let (lo, mean, hi) = l.instructions;
                    outln!(
                        "episode {e}, firmware in the loop: {} ticks; instructions per planning tick min {lo} / mean {mean:.0} / max {hi} ({:.1} % of the 50 Hz tick's {} cycles at the max, at one cycle per instruction); the M4 clock's cycles for the same work: mean {:.0} ({:.1} % of the budget of {})",
                        l.ticks,
                        100.0 * hi as f64 / clock::TICK_CYCLES as f64,
                        clock::TICK_CYCLES,
                        r.tick_cycles.1,
                        100.0 * r.tick_cycles.1 / l.budget as f64,
                        l.budget,
                    );
                    match &l.first_mismatch {
                        None => outln!("episode {e}: commands identical at every tick"),
                        Some((t, why)) => {
                            outln!("episode {e}: commands differ first at tick {t}: {why}")
                        }
                    }
                    j["firmware"] = serde_json::json!({
                        "ticks": l.ticks, "identical": l.first_mismatch.is_none(),
                        "first_mismatch": l.first_mismatch.as_ref().map(|m| m.0),
                        "instructions_min": lo, "instructions_mean": mean,
                        "instructions_max": hi, "budget_instructions": l.budget,
                        "tick_50hz_instructions": clock::TICK_CYCLES,
                    });
                    if l.first_mismatch.is_some() {
                        mismatch = true;
                    }
                }
                js.push(j);
            }
            Err(propnet_firmware_sim::SimError::Core(err)) => {
                outln!("boot refused: {err}");
                if cli.json {
                    outln!("{}", serde_json::json!({ "boot_refused": err.to_string() }));
                }
                return ExitCode::from(3);
            }
            Err(err) => {
                eprintln!("propnet-firmware-sim: episode {e}: {err}");
                return ExitCode::FAILURE;
            }
        }
    }
    if cli.json {
        outln!(
            "{}",
            serde_json::json!({ "task": task, "metric": metric, "episodes": js })
        );
    }
    if mismatch {
        eprintln!("propnet-firmware-sim: the firmware's commands differ from the host's");
        return ExitCode::FAILURE;
    }
    ExitCode::SUCCESS
}

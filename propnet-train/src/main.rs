//! The `propnet` command-line tool.

use clap::{Parser, Subcommand};
use propnet_core::ModelKind;
use propnet_tasks::{out, outln};
use propnet_train::blobio::{encode, write_atomic, AlignedBlob};
use propnet_train::scene::{RopeGraph, Scene};
use propnet_train::{dataset, demo, eval, import, reference, synth, HostError};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "propnet",
    version,
    about = "Propagation Networks: import, check, evaluate"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

/// The rope-graph option of the subcommands that run rope models.
#[derive(clap::Args, Debug, Clone, Copy)]
struct GraphArg {
    /// Rope: the graph's relations (`full`: the authors' 309 at 15 masses; `chain`: springs
    /// and mass-cylinder contacts only, 84). A model runs on the graph it was trained on:
    /// by default the layout its blob records (`full` if it records none; `train`: `full`),
    /// and a layout the blob contradicts is refused.
    #[arg(long)]
    rope_graph: Option<RopeGraph>,
}

#[derive(Subcommand)]
enum Cmd {
    /// Convert a published PropNet checkpoint (safetensors) into a blob.
    ImportAuthors {
        /// Scene of the checkpoint.
        #[arg(long, value_enum)]
        scene: Scene,
        /// `<scene>_weights.safetensors`.
        #[arg(long)]
        weights: PathBuf,
        /// `<scene>_stat.safetensors`.
        #[arg(long)]
        stat: PathBuf,
        /// Output blob (`.pnb`).
        #[arg(long)]
        out: PathBuf,
    },
    /// Run the core on the authors' validation rollouts and compare with their outputs.
    CheckReference {
        /// The blob.
        #[arg(long)]
        model: PathBuf,
        /// Scene.
        #[arg(long, value_enum)]
        scene: Scene,
        /// Directory holding `<scene>_valid_<i>.safetensors`.
        #[arg(long)]
        valid_dir: PathBuf,
        #[command(flatten)]
        graph: GraphArg,
        /// End with one JSON line.
        #[arg(long)]
        json: bool,
    },
    /// Rollout position MSE of a dynamics model over a dataset; for a latent (box) model,
    /// its decoder's position error and its roller's error relative to the latents' spread.
    Eval {
        /// The blob.
        #[arg(long)]
        model: PathBuf,
        /// Dataset (`states`, `attrs`, `actions`).
        #[arg(long)]
        data: PathBuf,
        /// Evaluate only N rollouts.
        #[arg(long)]
        limit: Option<usize>,
        /// The first rollout evaluated (e.g. the held-out split's start).
        #[arg(long, default_value_t = 0)]
        from: usize,
        #[command(flatten)]
        graph: GraphArg,
        /// End with one JSON line.
        #[arg(long)]
        json: bool,
    },
    /// Score candidate blobs by their pooled rollout MSE over evaluation sets (the mean over
    /// all the sets' rollouts together) and name the lowest: the checkpoint-selection rule
    /// of `models/README.md`. Prints each candidate as it is scored, then the ranking.
    Select {
        /// The candidate blobs (dynamics models of one scene).
        #[arg(long = "model", num_args = 1.., required = true)]
        models: Vec<PathBuf>,
        /// An evaluation set, `FILE`, `FILE:FROM` or `FILE:FROM:COUNT` (rollouts FROM to
        /// FROM + COUNT - 1); repeat for several. A range past the file's end is an error.
        #[arg(long = "set", required = true)]
        sets: Vec<propnet_train::select::EvalSet>,
        /// The incumbent's pooled score: a candidate is selected only if below it.
        #[arg(long)]
        beat: Option<f64>,
        /// Also write the scores as tab-separated values, rewritten after each candidate.
        #[arg(long)]
        out: Option<PathBuf>,
        #[command(flatten)]
        graph: GraphArg,
        /// End with one JSON line.
        #[arg(long)]
        json: bool,
    },
    /// Print what a blob holds and the workspace it needs.
    Info {
        /// The blob.
        #[arg(long)]
        model: PathBuf,
        /// Object capacity to size the workspace for.
        #[arg(long, default_value_t = 10)]
        objects: usize,
        /// Relation capacity to size the workspace for.
        #[arg(long, default_value_t = 18)]
        relations: usize,
        /// End with one JSON line.
        #[arg(long)]
        json: bool,
    },
    /// Average the weights of blobs of one spec and normalisation: checkpoints of one run,
    /// or runs fine-tuned from one blob (evaluate the result like any blob).
    Average {
        /// The blobs (same spec and normalisation), e.g. `--model snap/*.pnb`.
        #[arg(long = "model", num_args = 1.., required = true)]
        models: Vec<PathBuf>,
        /// Output blob.
        #[arg(long)]
        out: PathBuf,
    },
    /// Rewrite a blob in this build's format version, recording the relation layout its
    /// graphs had in training (blobs of format version 1 record none); weights unchanged.
    UpgradeBlob {
        /// The blob.
        #[arg(long)]
        model: PathBuf,
        /// The layout of its training graphs: `full` (cradle, box, the authors' rope graph)
        /// or `chain` (a rope model trained with `--rope-graph chain`).
        #[arg(long)]
        layout: RopeGraph,
        /// Output blob (may be the input; written atomically).
        #[arg(long)]
        out: PathBuf,
    },
    /// Write a blob of any model kind with seeded random weights (for benchmarks, fuzz
    /// seeds and tests; not a trained model).
    Synth {
        /// Model kind.
        #[arg(long, value_enum)]
        kind: KindArg,
        /// Scene whose input layout to use.
        #[arg(long, value_enum)]
        scene: Scene,
        /// Propagation steps.
        #[arg(long, default_value_t = 3)]
        steps: u8,
        /// Small widths instead of the published ones.
        #[arg(long)]
        small: bool,
        /// Seed of the weights.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Output blob.
        #[arg(long)]
        out: PathBuf,
    },
    /// Generate a dataset from a scene, in the reference layout (safetensors).
    Generate {
        /// Scene.
        #[arg(long, value_enum)]
        scene: Scene,
        /// Number of rollouts.
        #[arg(long)]
        rollouts: usize,
        /// Seed; rollout i uses a stream derived from (seed, i), so results do not depend
        /// on the thread count.
        #[arg(long)]
        seed: u64,
        /// Rope length in masses (10..=20).
        #[arg(long, default_value_t = 15)]
        rope_length: usize,
        /// Rope: start each rollout from the first state of a rollout drawn from this
        /// dataset (`rope_train` layout, same rope length) instead of a random rope; the
        /// cylinders and impulses are drawn anew.
        #[arg(long)]
        start_from: Option<PathBuf>,
        /// With `--start-from`: skip its first N rollouts (e.g. to start only from a
        /// validation split's starts).
        #[arg(long, requires = "start_from", default_value_t = 0)]
        start_skip: usize,
        /// With `--start-from`: only N of its rollouts (after `--start-skip`; e.g. to keep a
        /// validation split's starts out).
        #[arg(long, requires = "start_from")]
        start_limit: Option<usize>,
        /// Output file.
        #[arg(long)]
        out: PathBuf,
    },
    /// Re-simulate a reference dataset's rollouts and compare (validation of a scene).
    ValidateScene {
        /// Scene.
        #[arg(long, value_enum)]
        scene: Scene,
        /// Reference dataset.
        #[arg(long)]
        data: PathBuf,
        /// Only the first N rollouts.
        #[arg(long)]
        limit: Option<usize>,
        /// Write a PNG plot here.
        #[arg(long)]
        plot: Option<PathBuf>,
        /// Rope: also re-simulate whole rollouts from their first states, as is and with the
        /// moving masses moved by N(0, eps²) per coordinate (4 seeded draws per size), e.g.
        /// `--perturb 0.1,1`: how far the scene itself can be predicted.
        #[arg(long, value_delimiter = ',')]
        perturb: Vec<f64>,
        /// End with one JSON line.
        #[arg(long)]
        json: bool,
    },
    /// Train a model with burn (flex backend, autodiff) and export the best checkpoint as a
    /// blob: dynamics models selected by validation rollout MSE, the box latent model by
    /// its validation loss L_encode + λ L_forward / spread.
    Train {
        /// Scene.
        #[arg(long, value_enum)]
        scene: Scene,
        /// Model: in, vanilla or propnet.
        #[arg(long)]
        model: String,
        /// Training dataset(s): `FILE`, `FILE:FROM` or `FILE:FROM:COUNT` (a range of its
        /// rollouts, so the rest stays held out).
        #[arg(long, required = true)]
        data: Vec<PathBuf>,
        /// Validation dataset, `FILE[:FROM[:COUNT]]` (else the last --valid-frac of the
        /// training rollouts).
        #[arg(long)]
        valid: Option<PathBuf>,
        /// Output blob; checkpoints go to OUT.ckpt/.
        #[arg(long)]
        out: PathBuf,
        /// Propagation steps L (IN: 1).
        #[arg(long, default_value_t = 3)]
        steps: u8,
        /// Widths.
        #[arg(long, value_enum, default_value = "published")]
        size: propnet_train::train::Size,
        /// Epochs.
        #[arg(long, default_value_t = 20)]
        epochs: usize,
        /// Optimiser steps per epoch.
        #[arg(long, default_value_t = 500)]
        iters: usize,
        /// Graphs per batch.
        #[arg(long, default_value_t = 16)]
        batch: usize,
        /// Learning rate.
        #[arg(long, default_value_t = 1e-4)]
        lr: f64,
        /// Epochs without validation one-step-loss improvement before lr *= 0.8.
        #[arg(long, default_value_t = 3)]
        patience: usize,
        /// Epochs without validation rollout-MSE improvement before stopping.
        #[arg(long, default_value_t = 25)]
        stop_patience: usize,
        /// Std of Gaussian noise on the normalised input states.
        #[arg(long, default_value_t = 0.0)]
        noise: f32,
        /// Fraction of each batch drawn from event steps (velocity jumps: collisions).
        #[arg(long, default_value_t = 0.0)]
        focus: f64,
        /// Velocity jump marking an event step.
        #[arg(long, default_value_t = 50.0)]
        event_dv: f32,
        /// Loss.
        #[arg(long, value_enum, default_value = "l1")]
        loss: propnet_train::train::Loss,
        /// Steps of the multi-step loss (the model rolled out on its own predictions from
        /// each sampled state; 1 = one-step loss).
        #[arg(long, default_value_t = 1)]
        unroll: usize,
        /// Start from this blob (fine-tuning): its weights and normalisation.
        #[arg(long)]
        init: Option<PathBuf>,
        /// Box: weight λ of the roller's loss in L_encode + λ L_forward / spread.
        #[arg(long, default_value_t = 1.0)]
        forward_weight: f32,
        #[command(flatten)]
        graph: GraphArg,
        /// Held-out fraction when there is no --valid.
        #[arg(long, default_value_t = 0.1)]
        valid_frac: f64,
        /// Validation rollouts per epoch (at most).
        #[arg(long, default_value_t = 20)]
        valid_rollouts: usize,
        /// Seed.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Continue from OUT.ckpt/ (its saved config is used, except --epochs); an error if
        /// OUT.ckpt/ holds no checkpoint.
        #[arg(long)]
        resume: bool,
    },
    /// Run a measuring command and save what it measured as `results/NAME.json` (the
    /// command, its last output line, which must be JSON, the date, the commit and the
    /// machine): the records `propnet report` makes the docs from.
    Record {
        /// The record's name (`results/NAME.json`).
        name: String,
        /// Where records live.
        #[arg(long, default_value = "results")]
        dir: PathBuf,
        /// What the reader must know about the measurement (shown beside it).
        #[arg(long)]
        note: Option<String>,
        /// The command, after `--` (`propnet ...` or `propnet-firmware-sim ...` run this build).
        #[arg(last = true, required = true)]
        command: Vec<String>,
    },
    /// Write `docs/RESULTS.md`, `models/README.md` and `docs/figures/` from the records in
    /// `results/` and `models/manifest.toml`; with `--check`, fail if the committed files
    /// differ from that (or a shipped blob's SHA-256 from the manifest's).
    Report {
        /// Compare instead of writing.
        #[arg(long)]
        check: bool,
        /// The repository's root.
        #[arg(long, default_value = ".")]
        root: PathBuf,
    },
    /// End-to-end demo needing no external data: the shipped cradle model against the
    /// ground-truth simulator.
    Demo {
        /// The blob to run.
        #[arg(long, default_value = "models/cradle-propnet.pnb")]
        model: PathBuf,
        /// Initial angle of the left ball (degrees).
        #[arg(long, default_value_t = 45.0)]
        theta: f64,
    },
    /// A control task of the paper with the core's gradient planner, against the
    /// ground-truth scene: prints a table (and with --json a last line of JSON).
    Control {
        /// Task.
        #[arg(long, value_enum)]
        task: TaskArg,
        /// Models as LABEL=PATH (repeatable); default: the shipped PropNet and IN models.
        #[arg(long = "model")]
        models: Vec<String>,
        /// Number of targets (cradle).
        #[arg(long, default_value_t = 20)]
        targets: usize,
        /// Cradle: angles of a coarse scan (forward rollouts, evenly from 10° to 80°) whose
        /// best starts the Adam iterations; 0: start at 45°.
        #[arg(long, default_value_t = 0)]
        scan: usize,
        /// Episodes per condition (rope; default 5), or episodes (box; default 10).
        #[arg(long)]
        episodes: Option<usize>,
        /// Adam learning rate of the rope MPC (impulse units).
        #[arg(long, default_value_t = 5.0)]
        lr_rope: f32,
        #[command(flatten)]
        graph: GraphArg,
        /// Rope: the MPC's horizon, 10 or 3 (the microcontroller configuration).
        #[arg(long, default_value_t = propnet_tasks::rope::HORIZON)]
        horizon: usize,
        /// Adam learning rate of the box latent MPC (pusher velocity units).
        #[arg(long, default_value_t = 30.0)]
        lr_box: f32,
        /// Adam iterations per plan (default: cradle 50, rope 10 per tick, box 20 per tick).
        #[arg(long)]
        iters: Option<usize>,
        /// Adam learning rate (cradle: on the angle in radians).
        #[arg(long, default_value_t = 0.1)]
        lr: f32,
        /// Seed of the targets.
        #[arg(long, default_value_t = 2019)]
        seed: u64,
        /// Animation to write.
        #[arg(long, default_value = "target/control.gif")]
        gif: PathBuf,
        /// Print one JSON object of the table's numbers as the last line.
        #[arg(long)]
        json: bool,
    },
}

/// Control tasks.
#[derive(Clone, Copy, clap::ValueEnum)]
enum TaskArg {
    /// Newton's cradle: the left ball's angle for a target height of the right ball.
    Cradle,
    /// Rope: move the free end to a goal configuration.
    Rope,
    /// Box pushing under partial observation.
    Box,
}

/// Model kinds on the command line.
#[derive(Clone, Copy, clap::ValueEnum)]
enum KindArg {
    /// Interaction Network.
    In,
    /// Vanilla PropNet.
    Vanilla,
    /// PropNet.
    Propnet,
    /// Partial-observation latent model.
    Partial,
}

impl KindArg {
    fn kind(self) -> ModelKind {
        match self {
            KindArg::In => ModelKind::Interaction,
            KindArg::Vanilla => ModelKind::VanillaPropNet,
            KindArg::Propnet => ModelKind::PropNet,
            KindArg::Partial => ModelKind::PartialObs,
        }
    }
}

fn run(cli: Cli) -> Result<(), HostError> {
    match cli.cmd {
        Cmd::ImportAuthors {
            scene,
            weights,
            stat,
            out,
        } => {
            let blob = import::import_authors(scene, &weights, &stat)?;
            write_atomic(&out, blob.bytes())?;
            let m = blob.model()?;
            outln!(
                "wrote {} ({} bytes, {:?}, {} layers)",
                out.display(),
                blob.bytes().len(),
                m.kind(),
                m.spec().layers.len()
            );
        }
        Cmd::CheckReference {
            model,
            scene,
            valid_dir,
            graph: GraphArg { rope_graph },
            json,
        } => {
            let blob = AlignedBlob::read(&model)?;
            let m = blob.model()?;
            let report = reference::check(&m, scene, &valid_dir, rope_graph, !json)?;
            out!("{}", report.table());
            if json {
                outln!("{}", report.json());
            }
        }
        Cmd::Eval {
            model,
            data,
            limit,
            from,
            graph: GraphArg { rope_graph },
            json,
        } => {
            let blob = AlignedBlob::read(&model)?;
            let m = blob.model()?;
            if m.kind() == propnet_core::ModelKind::PartialObs {
                let r = eval::eval_box(&m, &data, from, limit, !json)?;
                outln!(
                    "eval box: {} rollouts from {from}, decoded position MAE {:.4}, roller error / latent spread: one step {:.4}, {} steps {:.4}",
                    r.rollouts,
                    r.decode_pos_mae,
                    r.roll1_rel,
                    eval::ROLL_STEPS,
                    r.roll10_rel
                );
                if json {
                    outln!("{}", r.json());
                }
                return Ok(());
            }
            let r = eval::eval(&m, &data, from, limit, rope_graph, !json)?;
            outln!(
                "eval {}: {} rollouts from {from}, MSE mean {:.4} median {:.4}",
                r.scene.name(),
                r.mse.len(),
                r.mean(),
                r.median()
            );
            if json {
                outln!("{}", r.json());
            }
        }
        Cmd::Select {
            models,
            sets,
            beat,
            out,
            graph: GraphArg { rope_graph },
            json,
        } => {
            let mut done = Vec::new();
            let sel =
                propnet_train::select::select(&models, &sets, beat, rope_graph, !json, |c| {
                    outln!("{}", c.line());
                    done.push(c.clone());
                    match &out {
                        Some(p) => propnet_train::select::write_tsv(p, &done),
                        None => Ok(()),
                    }
                })?;
            out!("{}", sel.table());
            if json {
                outln!("{}", sel.json());
            }
        }
        Cmd::Info {
            model,
            objects,
            relations,
            json,
        } => {
            let blob = AlignedBlob::read(&model)?;
            let m = blob.model()?;
            let s = m.spec();
            let b = blob.bytes();
            outln!(
                "format version {}, relation layout of the training graphs: {}",
                u32::from_le_bytes([b[8], b[9], b[10], b[11]]),
                s.relations
            );
            outln!(
                "kind {:?}, L = {}, decoder L = {}, history {}",
                s.kind,
                s.steps,
                s.decoder_steps,
                s.history
            );
            outln!("dims {:?}, dt {}", s.dims, s.dt);
            outln!("layers:");
            for (i, l) in s.layers.iter().enumerate() {
                outln!(
                    "  {i:2}: {:4} -> {:4}{}",
                    l.n_in,
                    l.n_out,
                    if l.relu { " relu" } else { "" }
                );
            }
            outln!(
                "arena at {objects} objects / {relations} relations: {} floats ({} bytes); {} multiply-adds per step",
                m.arena_floats(objects, relations),
                m.arena_bytes(objects, relations),
                m.multiply_adds(objects, relations)
            );
            outln!(
                "gradient calls (backward, MPC) at {objects} objects / {relations} relations: {} floats ({} bytes)",
                m.grad_arena_floats(objects, relations),
                4 * m.grad_arena_floats(objects, relations)
            );
            if json {
                outln!(
                    "{}",
                    serde_json::json!({
                        "objects": objects,
                        "relations": relations,
                        "blob_bytes": b.len(),
                        "relation_layout": s.relations.to_string(),
                        "arena_bytes": m.arena_bytes(objects, relations),
                        "grad_arena_bytes": 4 * m.grad_arena_floats(objects, relations),
                        "multiply_adds_per_step": m.multiply_adds(objects, relations),
                    })
                );
            }
        }
        Cmd::Average { models, out } => {
            let blobs = models
                .iter()
                .map(|p| AlignedBlob::read(p))
                .collect::<std::result::Result<Vec<_>, _>>()?;
            let avg = propnet_train::blobio::average(&blobs)?;
            write_atomic(&out, avg.bytes())?;
            outln!(
                "wrote {} (the mean of {} blobs' weights)",
                out.display(),
                blobs.len()
            );
        }
        Cmd::UpgradeBlob { model, layout, out } => {
            let layout = layout.layout();
            let blob = propnet_train::blobio::upgrade(&AlignedBlob::read(&model)?, layout)?;
            write_atomic(&out, blob.bytes())?;
            outln!(
                "wrote {} ({} bytes, format version {}, {layout} relation layout)",
                out.display(),
                blob.bytes().len(),
                propnet_core::blob::FORMAT_VERSION
            );
        }
        Cmd::Synth {
            kind,
            scene,
            steps,
            small,
            seed,
            out,
        } => {
            let spec = if small {
                synth::small_spec(kind.kind(), scene, steps)?
            } else {
                synth::published_spec(
                    kind.kind(),
                    scene,
                    steps,
                    synth::unit_norm(synth::core_dims(scene)),
                )?
            };
            let blob = encode(&spec, &synth::random_weights(&spec, seed))?;
            write_atomic(&out, blob.bytes())?;
            outln!(
                "wrote {} ({} bytes, {:?})",
                out.display(),
                blob.bytes().len(),
                spec.kind
            );
        }
        Cmd::Generate {
            scene,
            rollouts,
            seed,
            rope_length,
            start_from,
            start_skip,
            start_limit,
            out,
        } => {
            let t = dataset::generate(
                scene,
                rollouts,
                seed,
                rope_length,
                start_from.as_deref(),
                start_skip,
                start_limit,
                true,
            )?;
            dataset::write_safetensors(&out, &t)?;
            outln!(
                "wrote {} ({} rollouts of {})",
                out.display(),
                rollouts,
                scene.name()
            );
        }
        Cmd::ValidateScene {
            scene,
            data,
            limit,
            plot,
            perturb,
            json,
        } => {
            if !perturb.is_empty() && scene != Scene::Rope {
                return Err(HostError::Input("--perturb is for --scene rope".into()));
            }
            if scene == Scene::Rope {
                let v = dataset::validate_rope(&data, limit)?;
                outln!(
                    "rope vs {}: {} steps; one-step velocity error (max over masses) median {:.4} p90 {:.3} p99 {:.3} (mean speed {:.1}); first state: end-to-end median {:.1}, mean speed median {:.1}",
                    data.display(),
                    v.errors.len(),
                    v.quantile(0.5),
                    v.quantile(0.9),
                    v.quantile(0.99),
                    v.speed_scale,
                    v.initial_end_to_end(),
                    v.initial_speed()
                );
                for (step, rel_x, spring, vx) in &v.layout {
                    outln!(
                        "  step {step}: moving masses' mean x relative to the pin {rel_x:.1}, neighbour distance {spring:.2}, mean vx {vx:.1}"
                    );
                }
                let sens = if perturb.is_empty() {
                    None
                } else {
                    let r = dataset::rope_sensitivity(&data, limit, &perturb, 1)?;
                    let (mean, median) = dataset::RopeSensitivity::mean_median(&r.resim);
                    outln!(
                        "  whole rollouts re-simulated from the first state with the recorded impulses: position MSE vs recorded mean {mean:.4} median {median:.4}"
                    );
                    for (e, p) in r.eps.iter().zip(&r.perturbed) {
                        let (mean, median) = dataset::RopeSensitivity::mean_median(p);
                        outln!(
                            "  the same from starts moved by N(0, {e}²): MSE vs unmoved mean {mean:.4} median {median:.4}"
                        );
                    }
                    Some(r.json())
                };
                if json {
                    let mut j = v.json();
                    if let Some(s) = sens {
                        j["sensitivity"] = s;
                    }
                    outln!("{j}");
                }
                return Ok(());
            }
            if scene == Scene::Box {
                let v = dataset::box_stats(&data, limit)?;
                outln!("box statistics of {}:", data.display());
                outln!("{v}");
                return Ok(());
            }
            let v = dataset::validate_cradle(&data, limit, plot.as_deref(), !json)?;
            outln!(
                "cradle vs {}: {} rollouts, position MSE mean {:.4} max {:.4}; right-ball peak |diff| mean {:.3} max {:.3}",
                data.display(),
                v.rows.len(),
                v.mse_mean(),
                v.mse_max(),
                v.peak_abs_diff_mean(),
                v.peak_abs_diff_max()
            );
            if json {
                outln!("{}", v.json());
            }
        }
        Cmd::Train {
            scene,
            model,
            data,
            valid,
            out,
            steps,
            size,
            epochs,
            iters,
            batch,
            lr,
            patience,
            stop_patience,
            noise,
            focus,
            event_dv,
            loss,
            unroll,
            init,
            forward_weight,
            graph: GraphArg { rope_graph },
            valid_frac,
            valid_rollouts,
            seed,
            resume,
        } => {
            let steps = if model == "in" { 1 } else { steps };
            let cfg = propnet_train::train::TrainConfig {
                scene: scene.name().into(),
                model,
                steps,
                size,
                data,
                valid,
                valid_frac,
                valid_rollouts,
                epochs,
                iters,
                batch,
                lr,
                patience,
                stop_patience,
                noise,
                focus,
                event_dv,
                loss,
                seed,
                unroll,
                init,
                forward_weight,
                rope_graph: rope_graph.unwrap_or_default(),
            };
            let st = propnet_train::train::train(cfg, &out, resume, true)?;
            outln!(
                "trained {} epochs; best validation criterion (rollout MSE; box: L_encode + λ L_forward / spread) {:.4}; wrote {}",
                st.epoch,
                st.best.unwrap_or(f64::NAN),
                out.display()
            );
        }
        Cmd::Record {
            name,
            dir,
            note,
            command,
        } => {
            let root = dir.parent().filter(|p| !p.as_os_str().is_empty());
            let rec =
                propnet_train::report::record(&command, root.unwrap_or(Path::new(".")), note)?;
            let path = propnet_train::report::write_record(&dir, &name, &rec)?;
            outln!(
                "recorded {} ({} s, commit {})",
                path.display(),
                rec.seconds,
                rec.commit
            );
        }
        Cmd::Report { check, root } => {
            let files = propnet_train::report::report(&root, check)?;
            if check {
                outln!("docs/RESULTS.md and models/README.md match the records");
            } else {
                for f in files {
                    outln!("wrote {}", f.display());
                }
            }
        }
        Cmd::Demo { model, theta } => out!("{}", demo::demo(&model, theta)?),
        Cmd::Control {
            task,
            models,
            targets,
            scan,
            episodes,
            lr_rope,
            graph: GraphArg { rope_graph },
            horizon,
            lr_box,
            iters,
            lr,
            seed,
            gif,
            json,
        } => {
            let models = parse_models(&models, task)?;
            if let Some(dir) = gif.parent() {
                std::fs::create_dir_all(dir).map_err(|source| HostError::Io {
                    path: dir.display().to_string(),
                    source,
                })?;
            }
            match task {
                TaskArg::Cradle => {
                    let t = propnet_train::control::CradleTask {
                        targets,
                        scan,
                        iters: iters.unwrap_or(50),
                        lr,
                        seed,
                        ..Default::default()
                    };
                    out!(
                        "{}",
                        propnet_train::control::cradle_report(&t, &models, json, Some(&gif))?
                    );
                }
                TaskArg::Rope => {
                    let t = propnet_train::control::RopeTask {
                        episodes: episodes.unwrap_or(5),
                        seed,
                        mpc: propnet_tasks::rope::MpcSettings {
                            iters: iters.unwrap_or(10),
                            lr: lr_rope,
                            horizon,
                            ..Default::default()
                        },
                        graph: rope_graph,
                        ..Default::default()
                    };
                    out!(
                        "{}",
                        propnet_train::control::rope_report(&t, &models, json, Some(&gif))?
                    );
                }
                TaskArg::Box => {
                    let d = propnet_train::control::BoxTask::default();
                    let t = propnet_train::control::BoxTask {
                        episodes: episodes.unwrap_or(d.episodes),
                        mpc: propnet_tasks::boxes::MpcSettings {
                            iters: iters.unwrap_or(d.mpc.iters),
                            lr: lr_box,
                            ..d.mpc
                        },
                        seed,
                    };
                    out!(
                        "{}",
                        propnet_train::control::box_report(&t, &models, json, Some(&gif))?
                    );
                }
            }
        }
    }
    Ok(())
}

/// `LABEL=PATH` model arguments, or the task's shipped models.
fn parse_models(args: &[String], task: TaskArg) -> Result<Vec<(String, PathBuf)>, HostError> {
    if args.is_empty() {
        let scene = match task {
            TaskArg::Cradle => "cradle",
            TaskArg::Rope => "rope",
            TaskArg::Box => "box",
        };
        return Ok(vec![
            (
                "PropNet".into(),
                PathBuf::from(format!("models/{scene}-propnet.pnb")),
            ),
            ("IN".into(), PathBuf::from(format!("models/{scene}-in.pnb"))),
        ]);
    }
    args.iter()
        .map(|a| match a.split_once('=') {
            Some((l, p)) if !l.is_empty() && !p.is_empty() => Ok((l.to_string(), PathBuf::from(p))),
            _ => Err(HostError::Input(format!(
                "--model {a}: expected LABEL=PATH"
            ))),
        })
        .collect()
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("propnet: {e}");
            ExitCode::FAILURE
        }
    }
}

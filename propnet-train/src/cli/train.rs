//! `propnet train`.

use super::prelude::*;

/// Train a model with burn (flex backend, autodiff) and export the best checkpoint as a
/// blob: dynamics models selected by validation rollout MSE, the box latent model by
/// its validation loss L_encode + λ L_forward / spread.
#[derive(clap::Args)]
pub struct Args {
    /// Scene.
    #[arg(long, value_enum)]
    pub scene: Scene,
    /// Architecture.
    #[arg(long, value_enum)]
    pub model: propnet_train::train::Arch,
    /// Training dataset(s): `FILE`, `FILE:FROM` or `FILE:FROM:COUNT` (a range of its
    /// rollouts, so the rest stays held out).
    #[arg(long, required = true)]
    pub data: Vec<PathBuf>,
    /// Validation dataset, `FILE[:FROM[:COUNT]]` (else the last --valid-frac of the
    /// training rollouts).
    #[arg(long)]
    pub valid: Option<PathBuf>,
    /// Output blob; checkpoints go to OUT.ckpt/.
    #[arg(long)]
    pub out: PathBuf,
    /// Propagation steps L (IN: 1).
    #[arg(long, default_value_t = 3)]
    pub steps: u8,
    /// Widths.
    #[arg(long, value_enum, default_value = "published")]
    pub size: propnet_train::train::Size,
    /// Epochs.
    #[arg(long, default_value_t = 20)]
    pub epochs: usize,
    /// Optimiser steps per epoch.
    #[arg(long, default_value_t = 500)]
    pub iters: usize,
    /// Graphs per batch.
    #[arg(long, default_value_t = 16)]
    pub batch: usize,
    /// Learning rate.
    #[arg(long, default_value_t = 1e-4)]
    pub lr: f64,
    /// Epochs without validation one-step-loss improvement before lr *= 0.8.
    #[arg(long, default_value_t = 3)]
    pub patience: usize,
    /// Epochs without validation rollout-MSE improvement before stopping.
    #[arg(long, default_value_t = 25)]
    pub stop_patience: usize,
    /// Std of Gaussian noise on the normalised input states.
    #[arg(long, default_value_t = 0.0)]
    pub noise: f32,
    /// Fraction of each batch drawn from event steps (velocity jumps: collisions).
    #[arg(long, default_value_t = 0.0)]
    pub focus: f64,
    /// Velocity jump marking an event step.
    #[arg(long, default_value_t = 50.0)]
    pub event_dv: f32,
    /// Loss.
    #[arg(long, value_enum, default_value = "l1")]
    pub loss: propnet_train::train::Loss,
    /// Steps of the multi-step loss (the model rolled out on its own predictions from
    /// each sampled state; 1 = one-step loss). Box: with --init, fine-tunes only the roller
    /// on this many open-loop predictions from the init encoder's latents.
    #[arg(long, default_value_t = 1)]
    pub unroll: usize,
    /// Start from this blob (fine-tuning): its weights and normalisation.
    #[arg(long)]
    pub init: Option<PathBuf>,
    /// Box: weight λ of the roller's loss in L_encode + λ L_forward / spread.
    #[arg(long, default_value_t = 1.0)]
    pub forward_weight: f32,
    /// Box: weight μ of the metric loss tying the latent distance of two frames to the
    /// Chamfer distance of their visible boxes (0: none).
    #[arg(long, default_value_t = 0.0)]
    pub metric_weight: f32,
    /// Box: the metric loss compares the logarithms of the relative distances
    /// (`ln(d_z / mean d_z + ε)` against `ln(C / mean C + ε)`), so that near piles are
    /// ranked as carefully as far ones, instead of the relative distances themselves.
    #[arg(long)]
    pub metric_log: bool,
    /// Box: the training rollouts come in groups of this many sharing a pile (`propnet
    /// generate --group`): the metric loss compares one pile pushed two ways at one step.
    #[arg(long, default_value_t = 1)]
    pub pair_group: usize,
    /// Box: the roller's hidden widths, comma-separated (default: one layer of the size's
    /// width, the published 100; with --init, the init blob's roller). With --init and
    /// --unroll > 1 they may differ from the init blob's: its encoder and decoder are kept
    /// and the roller starts afresh.
    #[arg(long, value_delimiter = ',')]
    pub roller_hidden: Vec<u16>,
    /// Box: a roller that starts afresh (--roller-hidden) starts as the identity on its
    /// newest latent (ReLU pairs carry z and -z through the first 2 Z units of each hidden
    /// layer), so that training learns the latent's change; hidden widths at least 2 Z.
    #[arg(long)]
    pub roller_identity: bool,
    #[command(flatten)]
    pub graph: GraphArg,
    /// Held-out fraction when there is no --valid.
    #[arg(long, default_value_t = 0.1)]
    pub valid_frac: f64,
    /// Validation rollouts per epoch (at most).
    #[arg(long, default_value_t = 20)]
    pub valid_rollouts: usize,
    /// Seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Validate, select and export an average of the weights over epochs,
    /// `avg = β avg + (1 - β) w` after each epoch, with this β (0: the raw weights); with
    /// --init it starts at the initial weights.
    #[arg(long, default_value_t = 0.0)]
    pub average: f64,
    /// Continue from OUT.ckpt/ (its saved config is used, except --epochs and --average); an
    /// error if OUT.ckpt/ holds no checkpoint.
    #[arg(long)]
    pub resume: bool,
}

/// Runs `propnet train`.
pub fn run(args: Args) -> Result<(), HostError> {
    let Args {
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
        metric_weight,
        metric_log,
        pair_group,
        roller_hidden,
        roller_identity,
        graph: GraphArg { rope_graph },
        valid_frac,
        valid_rollouts,
        seed,
        average,
        resume,
    } = args;
    if !(0.0..1.0).contains(&average) {
        return Err(HostError::Input(format!(
            "--average {average}: β must be in [0, 1)"
        )));
    }
    let steps = if model == propnet_train::train::Arch::In {
        1
    } else {
        steps
    };
    let cfg = propnet_train::train::TrainConfig {
        scene,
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
        metric_weight,
        metric_log,
        pair_group,
        roller_hidden,
        roller_identity,
        rope_graph: rope_graph.unwrap_or_default(),
        average,
    };
    let criterion = match (cfg.scene, cfg.unroll) {
        (Scene::Box, 2..) => "the roller's open-loop error / latent spread",
        (Scene::Box, _) => "L_encode + λ L_forward / spread",
        _ => "rollout MSE",
    };
    let st = propnet_train::train::train(cfg, &out, resume, true)?;
    outln!(
        "trained {} epochs; best validation criterion ({criterion}) {:.4}; wrote {}",
        st.epoch,
        st.best.unwrap_or(f64::NAN),
        out.display()
    );
    Ok(())
}

//! The epoch loop every model's training shares: per epoch a sample stream of its own (a
//! resumed run draws what an uninterrupted one would), `iters` Adam steps on the model's
//! batch loss with a progress bar, the weight average, validation, the learning-rate
//! plateau, the best blob, the kill-safe checkpoint, the epoch's line and early stopping.
//! What differs between the dynamics models and the box latent model is a [`Trainee`].

use super::model::Net;
use super::{average_update, save_checkpoint, CurveLabels, TrainConfig, TrainState};
use crate::blobio::{encode, write_atomic, AlignedBlob};
use crate::error::Result;
use burn::optim::GradientsParams;
use burn::tensor::Tensor;
use propnet_core::ModelSpec;
use propnet_tasks::Rng;
use std::path::Path;
use std::time::Instant;

/// What one epoch's validation gave.
pub(crate) struct Validation {
    /// The selection criterion (lower is better): the best epoch's blob is exported.
    pub select: f64,
    /// The loss whose plateau (`cfg.patience` epochs without improvement) lowers the
    /// learning rate.
    pub plateau: f64,
    /// The history's sixth column.
    pub column: f64,
    /// The epoch line's account of the validation, given the best criterion so far.
    pub describe: Box<dyn Fn(f64) -> String>,
}

/// A model's part in the shared loop.
pub(crate) trait Trainee {
    /// What a training sample is counted as on the epoch line (`graphs`, `samples`).
    const UNIT: &'static str;
    /// What the early stop waits on, for its message.
    const CRITERION: &'static str;
    /// The loss of one batch drawn from `rng` (the epoch's sample stream).
    fn batch_loss(&mut self, net: &Net, rng: &mut Rng) -> Result<Tensor<1>>;
    /// Validates after an epoch: `raw` the weights trained, `selected` the blob that is
    /// selected and exported (the weight average, with one); `rng` the epoch's stream.
    fn validate(
        &mut self,
        raw: &[f32],
        selected: &AlignedBlob,
        rng: &mut Rng,
    ) -> Result<Validation>;
}

/// A run's model and optimiser as the loop takes them over.
pub(crate) struct Run<'a> {
    /// The config.
    pub cfg: &'a TrainConfig,
    /// The checkpoint directory.
    pub dir: &'a Path,
    /// Where the best blob goes.
    pub out: &'a Path,
    /// The model's spec.
    pub spec: &'a ModelSpec,
    /// The curve's labels.
    pub labels: &'a CurveLabels,
    /// Whether to draw progress bars.
    pub progress: bool,
}

/// Runs the epochs `state.epoch..cfg.epochs` of `trainee` from `net` and `optim`, averaging
/// the weights from `average` on when `cfg.average > 0`.
pub(crate) fn run_epochs<T: Trainee>(
    run: Run<'_>,
    mut net: Net,
    mut state: TrainState,
    mut optim: burn::optim::ModuleOptimizer,
    mut average: Option<Vec<f32>>,
    trainee: &mut T,
) -> Result<TrainState> {
    let cfg = run.cfg;
    for epoch in state.epoch..cfg.epochs {
        let mut rng = Rng::for_rollout(cfg.seed, epoch as u64);
        let bar = crate::progress::bar(
            cfg.iters as u64,
            &format!("epoch {}/{}", epoch + 1, cfg.epochs),
            run.progress,
        );
        let t0 = Instant::now();
        let mut loss_sum = 0.0;
        for it in 0..cfg.iters {
            let loss = trainee.batch_loss(&net, &mut rng)?;
            loss_sum += loss.clone().into_scalar::<f32>() as f64;
            let grads = GradientsParams::from_grads(loss.backward(), &net);
            net = optim.step(state.lr, net, grads);
            bar.inc(1);
            if it % 10 == 0 {
                bar.set_message(format!(
                    "epoch {}/{} loss {:.4}",
                    epoch + 1,
                    cfg.epochs,
                    loss_sum / (it + 1) as f64
                ));
            }
        }
        bar.finish_and_clear();
        let rate = (cfg.iters * cfg.batch) as f64 / t0.elapsed().as_secs_f64();
        let raw = net.weights();
        let blob = encode(run.spec, &raw)?;
        if cfg.average > 0.0 {
            average = Some(average_update(average.as_deref(), &raw, cfg.average));
        }
        let selected = match &average {
            Some(a) => encode(run.spec, a)?,
            None => blob.clone(),
        };
        let v = trainee.validate(&raw, &selected, &mut rng)?;
        let train_loss = loss_sum / cfg.iters.max(1) as f64;
        state
            .history
            .push((epoch + 1, train_loss, v.select, state.lr, rate, v.column));
        if state.end_epoch(epoch, v.select, v.plateau, cfg.patience) {
            write_atomic(run.out, selected.bytes())?;
        }
        let avg_blob = average.is_some().then_some(&selected);
        save_checkpoint(run.dir, &blob, avg_blob, &optim, &state, run.labels)?;
        eprintln!(
            "epoch {:3}: train loss {train_loss:.5}  {}  lr {:.2e}  {rate:.0} {}/s",
            epoch + 1,
            (v.describe)(state.best.unwrap_or(f64::NAN)),
            state.lr,
            T::UNIT,
        );
        if state.since_best >= cfg.stop_patience {
            eprintln!(
                "stopping: no {} improvement for {} epochs",
                T::CRITERION,
                cfg.stop_patience
            );
            break;
        }
    }
    Ok(state)
}

//! A run's progress against samples seen: the validation criterion and the training speed
//! per epoch, from its checkpoint (`state.json`, `config.json`), beside reference models
//! placed at the samples their own training saw.

use super::{read_json, TrainConfig, TrainState};
use crate::error::{HostError, Result};
use crate::plot::{xy_plot, Series};
use plotters::style::RGBColor;
use std::path::Path;

/// A reference model on the run's validation split, at the samples its training saw.
#[derive(Clone, Debug)]
pub struct Reference {
    /// Label.
    pub label: String,
    /// Training samples (graphs) it saw.
    pub samples: f64,
    /// Validation rollout MSE, mean and median.
    pub mean: f64,
    /// Median.
    pub median: f64,
}

/// One epoch of a run.
#[derive(Clone, Copy, Debug)]
pub struct Point {
    /// Epoch (1-based).
    pub epoch: usize,
    /// Training samples (graphs) seen by its end.
    pub samples: f64,
    /// Validation rollout MSE (mean) of the epoch's weights (its weight average with
    /// `--average`).
    pub valid: f64,
    /// Training speed, graphs/s.
    pub graphs_per_s: f64,
    /// Learning rate.
    pub lr: f64,
}

/// The run's points: `iters × batch` samples per epoch.
pub fn points(dir: &Path) -> Result<(TrainConfig, Vec<Point>)> {
    let cfg: TrainConfig = read_json(&dir.join("config.json"))?;
    let st: TrainState = read_json(&dir.join("state.json"))?;
    let per_epoch = (cfg.iters * cfg.batch) as f64;
    let pts = st
        .history
        .iter()
        .map(|h| Point {
            epoch: h.0,
            samples: h.0 as f64 * per_epoch,
            valid: h.2,
            graphs_per_s: h.4,
            lr: h.3,
        })
        .collect();
    Ok((cfg, pts))
}

/// The table (every `every`-th epoch, the best and the last) and the two figures:
/// validation MSE against samples seen (log-log, references as dots) at `png`, graphs/s
/// against samples seen at `speed_png`.
pub fn report(
    dir: &Path,
    refs: &[Reference],
    every: usize,
    png: &Path,
    speed_png: &Path,
) -> Result<(String, serde_json::Value)> {
    let (cfg, pts) = points(dir)?;
    let Some(last) = pts.last().copied() else {
        return Err(HostError::Input(format!(
            "{}: the run has no finished epoch",
            dir.display()
        )));
    };
    let best = pts
        .iter()
        .copied()
        .min_by(|a, b| a.valid.total_cmp(&b.valid))
        .unwrap_or(last);
    let mut s = format!(
        "{}: {} {:?} ({:?}), {} samples per epoch (iters {} x batch {}), {} epochs, {:.1} M samples seen\n\n\
         | epoch | samples seen (M) | validation MSE (mean) | graphs/s | lr |\n|---|---|---|---|---|\n",
        dir.display(),
        cfg.scene.name(),
        cfg.model,
        cfg.size,
        cfg.iters * cfg.batch,
        cfg.iters,
        cfg.batch,
        last.epoch,
        last.samples / 1e6
    );
    for p in &pts {
        if p.epoch % every.max(1) == 0
            || p.epoch == 1
            || p.epoch == best.epoch
            || p.epoch == last.epoch
        {
            s.push_str(&format!(
                "| {}{} | {:.2} | {:.4} | {:.0} | {:.2e} |\n",
                p.epoch,
                if p.epoch == best.epoch { " (best)" } else { "" },
                p.samples / 1e6,
                p.valid,
                p.graphs_per_s,
                p.lr
            ));
        }
    }
    s.push('\n');
    for r in refs {
        s.push_str(&format!(
            "{}: {:.1} M samples, validation MSE {:.4} mean, {:.4} median\n",
            r.label,
            r.samples / 1e6,
            r.mean,
            r.median
        ));
    }
    let speeds: Vec<f64> = pts.iter().map(|p| p.graphs_per_s).collect();
    let mean_speed = speeds.iter().sum::<f64>() / speeds.len() as f64;
    s.push_str(&format!(
        "training speed: {mean_speed:.0} graphs/s mean over the epochs (min {:.0}, max {:.0})\n",
        speeds.iter().copied().fold(f64::INFINITY, f64::min),
        speeds.iter().copied().fold(0.0, f64::max)
    ));
    // Diverged epochs (1e30) are drawn at 1e6 so the rest stays readable.
    let curve: Vec<(f64, f64)> = pts
        .iter()
        .map(|p| (p.samples.log10(), p.valid.min(1e6)))
        .collect();
    let dots: Vec<Vec<(f64, f64)>> = refs
        .iter()
        .map(|r| vec![(r.samples.log10(), r.mean)])
        .collect();
    let colors = [
        RGBColor(220, 50, 50),
        RGBColor(40, 160, 60),
        RGBColor(150, 60, 200),
    ];
    let mut series = vec![Series {
        label: "this run (validation mean)",
        points: &curve,
        dots: false,
        color: RGBColor(30, 90, 200),
    }];
    for (i, (r, d)) in refs.iter().zip(&dots).enumerate() {
        series.push(Series {
            label: &r.label,
            points: d,
            dots: true,
            color: colors[i % colors.len()],
        });
    }
    xy_plot(
        png,
        &format!(
            "{} {:?}: validation rollout MSE against samples seen",
            cfg.scene.name(),
            cfg.model
        ),
        "training samples seen (log10 graphs)",
        "validation rollout position MSE, mean (log; diverged = 1e6)",
        &series,
        true,
    )?;
    let speed: Vec<(f64, f64)> = pts
        .iter()
        .map(|p| (p.samples / 1e6, p.graphs_per_s))
        .collect();
    xy_plot(
        speed_png,
        &format!("{} {:?}: training speed", cfg.scene.name(), cfg.model),
        "training samples seen (M graphs)",
        "graphs/s (one epoch)",
        &[Series {
            label: "graphs/s",
            points: &speed,
            dots: false,
            color: RGBColor(30, 90, 200),
        }],
        false,
    )?;
    s.push_str(&format!(
        "wrote {} and {}\n",
        png.display(),
        speed_png.display()
    ));
    let js = serde_json::json!({
        "run": dir.display().to_string(),
        "samples_per_epoch": cfg.iters * cfg.batch,
        "epoch": pts.iter().map(|p| p.epoch).collect::<Vec<_>>(),
        "valid_mean": pts.iter().map(|p| p.valid).collect::<Vec<_>>(),
        "graphs_per_s": speeds,
        "best_epoch": best.epoch,
        "best_valid_mean": best.valid,
        "mean_graphs_per_s": mean_speed,
        "references": refs.iter().map(|r| serde_json::json!({
            "label": r.label, "samples": r.samples, "mean": r.mean, "median": r.median
        })).collect::<Vec<_>>(),
    });
    Ok((s, js))
}

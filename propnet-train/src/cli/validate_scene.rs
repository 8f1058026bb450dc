//! `propnet validate-scene`.

use super::prelude::*;

/// Re-simulate a reference dataset's rollouts and compare (validation of a scene).
#[derive(clap::Args)]
pub struct Args {
    /// Scene.
    #[arg(long, value_enum)]
    pub scene: Scene,
    /// Reference dataset.
    #[arg(long)]
    pub data: PathBuf,
    /// Only the first N rollouts.
    #[arg(long)]
    pub limit: Option<usize>,
    /// Write a PNG plot here.
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// Rope: also re-simulate whole rollouts from their first states, as is and with the
    /// moving masses moved by N(0, eps²) per coordinate (4 seeded draws per size), e.g.
    /// `--perturb 0.1,1`: how far the scene itself can be predicted.
    #[arg(long, value_delimiter = ',')]
    pub perturb: Vec<f64>,
    /// End with one JSON line.
    #[arg(long)]
    pub json: bool,
}

/// Runs `propnet validate-scene`.
pub fn run(args: Args) -> Result<(), HostError> {
    let Args {
        scene,
        data,
        limit,
        plot,
        perturb,
        json,
    } = args;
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
    Ok(())
}

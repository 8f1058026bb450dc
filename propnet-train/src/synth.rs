//! Synthetic models: every kind at any shape, with seeded random weights (PyTorch's default
//! `U(-1/sqrt(in), 1/sqrt(in))`). For benchmarks, property tests and the demo; not trained.

use crate::error::Result;
use crate::scene::Scene;
use propnet_core::blob::{Dims, Norm, PropNetShape, Stat, VanillaShape};
use propnet_core::{ModelKind, ModelSpec};

/// The seeded generator (SplitMix64) shared with the scenes.
pub use propnet_tasks::Rng;

/// Random weights for every layer of `spec`, in blob order.
pub fn random_weights(spec: &ModelSpec, seed: u64) -> Vec<f32> {
    let mut rng = Rng::new(seed);
    let mut w = Vec::new();
    for l in &spec.layers {
        let bound = 1.0 / (l.n_in as f32).sqrt();
        for _ in 0..(l.n_in as usize + 1) * l.n_out as usize {
            w.push(rng.uniform_f32(-bound, bound));
        }
    }
    w
}

/// Core input layout of a scene (`pos` 2 for dynamics, 0 for box; box actions per step).
pub fn core_dims(scene: Scene) -> Dims {
    let g = scene.dims();
    Dims {
        attr: g.attr as u8,
        state: g.state as u8,
        action: if scene == Scene::Box {
            2
        } else {
            g.action as u8
        },
        rel_attr: g.rel_attr as u8,
        pos: if scene == Scene::Box { 0 } else { 2 },
    }
}

/// Identity normalisation (mean 0, std 1) for `dims`.
pub fn unit_norm(dims: Dims) -> Norm {
    let unit = Stat {
        mean: 0.0,
        std: 1.0,
    };
    Norm {
        attr: (0..dims.attr).map(|_| unit).collect(),
        state: (0..dims.state).map(|_| unit).collect(),
        action: (0..dims.action).map(|_| unit).collect(),
    }
}

/// A spec of `kind` for `scene` at the published widths (Vanilla and IN use the same
/// relation/object widths: relation 150-150-150-100, object 100-100).
pub fn published_spec(kind: ModelKind, scene: Scene, steps: u8, norm: Norm) -> Result<ModelSpec> {
    let dims = core_dims(scene);
    let dt = scene.dt();
    let v = VanillaShape {
        relation: &[150, 150, 150, 100],
        object: &[100, 100],
        predictor: &[100],
    };
    let p = PropNetShape::PUBLISHED;
    Ok(match kind {
        ModelKind::PropNet => ModelSpec::propnet(dims, norm, dt, steps, &p)?,
        ModelKind::VanillaPropNet => ModelSpec::vanilla(dims, norm, dt, steps, &v)?,
        ModelKind::Interaction => ModelSpec::interaction(dims, norm, dt, &v)?,
        ModelKind::PartialObs => ModelSpec::partial_obs(dims, norm, 2, 1, 5, 100, &p, &p, &[100])?,
    })
}

/// A small spec of `kind` with the layout of `scene` (for fast tests).
pub fn small_spec(kind: ModelKind, scene: Scene, steps: u8) -> Result<ModelSpec> {
    let dims = core_dims(scene);
    let norm = unit_norm(dims);
    let dt = scene.dt();
    let v = VanillaShape {
        relation: &[12, 9],
        object: &[10],
        predictor: &[7],
    };
    let p = PropNetShape {
        obj_enc: &[11, 10],
        rel_enc: &[13, 12],
        effect: 9,
        predictor: &[8],
    };
    Ok(match kind {
        ModelKind::PropNet => ModelSpec::propnet(dims, norm, dt, steps, &p)?,
        ModelKind::VanillaPropNet => ModelSpec::vanilla(dims, norm, dt, steps, &v)?,
        ModelKind::Interaction => ModelSpec::interaction(dims, norm, dt, &v)?,
        ModelKind::PartialObs => {
            ModelSpec::partial_obs(dims, norm, steps, 1, 3, 16, &p, &p, &[20])?
        }
    })
}

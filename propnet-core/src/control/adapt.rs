//! Online estimation of attributes (mass, stiffness, size, ...): gradient descent on the
//! error between the model's prediction from the previous observation and what was
//! observed next.

use crate::error::{Error, Result};
use crate::graph::{Graph, MAX_ATTR, MAX_STATE};
use crate::model::{Engine, GraphGrad};

/// What one [`adapt_attributes`] step measured.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdaptReport {
    /// Prediction error before the update: the mean over objects and velocity components
    /// of `((v_pred - v_obs) / std_v)^2`.
    pub error: f32,
    /// Largest absolute change of an attribute.
    pub max_change: f32,
}

/// One SGD step on the attributes of `g` selected by `mask` (per object and component):
/// `attr -= lr * d error / d attr`, where `error` is the normalised squared error between
/// the velocities predicted from `g` (the previous observation, with the current attribute
/// estimates) and the observed next velocities `observed` `(n_objects)` rows. Changes are
/// limited to `max_step` per call. `grad` is scratch. On error nothing changes.
#[allow(clippy::too_many_arguments)]
pub fn adapt_attributes<const N: usize, const R: usize, const F: usize>(
    engine: &mut Engine<'_, '_, N, R, F>,
    g: &mut Graph<N, R>,
    observed: &[[f32; MAX_STATE]],
    mask: &[[bool; MAX_ATTR]; N],
    lr: f32,
    max_step: f32,
    grad: &mut GraphGrad<N, R>,
) -> Result<AdaptReport> {
    let error = attribute_gradient(engine, g, observed, lr, max_step, grad)?;
    let dims = g.dims();
    let mut max_change = 0f32;
    for ((row, grow), m) in g.attr_rows_mut().iter_mut().zip(&grad.attr).zip(mask) {
        for k in 0..dims.attr {
            if m[k] {
                let d = (lr * grow[k]).clamp(-max_step, max_step);
                row[k] -= d;
                max_change = max_change.max(d.abs());
            }
        }
    }
    Ok(AdaptReport { error, max_change })
}

/// One SGD step on a factor shared by the attributes of `g` selected by `mask`, for an
/// attribute known up to one common scale (a miscalibrated sensor, a unit): each selected
/// `attr` becomes `attr * (1 - d)`, with `d = lr * d error / d log(scale)
/// = lr * sum(attr * d error / d attr)` over the selected attributes, limited to
/// `|d| <= max_step < 1`. Every object's prediction error moves the one factor, so objects
/// whose own attribute gets no gradient at a step (no contact) are corrected by the others.
/// `error`, `observed` and `grad` as in [`adapt_attributes`]; `max_change` is `|d|`. On
/// error nothing changes.
#[allow(clippy::too_many_arguments)]
pub fn adapt_attribute_scale<const N: usize, const R: usize, const F: usize>(
    engine: &mut Engine<'_, '_, N, R, F>,
    g: &mut Graph<N, R>,
    observed: &[[f32; MAX_STATE]],
    mask: &[[bool; MAX_ATTR]; N],
    lr: f32,
    max_step: f32,
    grad: &mut GraphGrad<N, R>,
) -> Result<AdaptReport> {
    if max_step >= 1.0 {
        return Err(Error::CallParameter {
            what: "max_step of a shared scale must be < 1",
        });
    }
    let error = attribute_gradient(engine, g, observed, lr, max_step, grad)?;
    let dims = g.dims();
    // d error / d log(scale), summed in object then component order.
    let mut dlog = 0f32;
    for ((row, grow), m) in g.attr_rows().iter().zip(&grad.attr).zip(mask) {
        for k in 0..dims.attr {
            if m[k] {
                dlog += row[k] * grow[k];
            }
        }
    }
    let d = (lr * dlog).clamp(-max_step, max_step);
    for (row, m) in g.attr_rows_mut().iter_mut().zip(mask) {
        for k in 0..dims.attr {
            if m[k] {
                row[k] *= 1.0 - d;
            }
        }
    }
    Ok(AdaptReport {
        error,
        max_change: d.abs(),
    })
}

/// The prediction error of [`adapt_attributes`] and, in `grad.attr`, its gradient with
/// respect to every attribute of `g`; checks the call's parameters and that the gradient
/// is finite.
fn attribute_gradient<const N: usize, const R: usize, const F: usize>(
    engine: &mut Engine<'_, '_, N, R, F>,
    g: &Graph<N, R>,
    observed: &[[f32; MAX_STATE]],
    lr: f32,
    max_step: f32,
    grad: &mut GraphGrad<N, R>,
) -> Result<f32> {
    if !(lr.is_finite() && max_step >= 0.0 && max_step.is_finite()) {
        return Err(Error::CallParameter {
            what: "lr must be finite and max_step finite and >= 0",
        });
    }
    let n = g.n_objects();
    if observed.len() != n {
        return Err(Error::CallShape {
            what: "observed",
            expected: n,
            found: observed.len(),
        });
    }
    if let Some(i) = observed
        .iter()
        .position(|r| r.iter().any(|v| !v.is_finite()))
    {
        return Err(Error::InputNotFinite { index: i });
    }
    let spec = engine.model().spec();
    let pos = spec.dims.pos as usize;
    let vstd = spec.velocity_stats().map(|s| s.std);
    let mut next = [[0f32; MAX_STATE]; N];
    engine.predict_next(g, &mut next[..n])?;
    let count = (n * pos).max(1) as f32;
    let mut dnext = [[0f32; MAX_STATE]; N];
    let mut err = 0.0;
    for ((d, p), o) in dnext.iter_mut().zip(&next[..n]).zip(observed) {
        for k in 0..pos {
            let e = (p[pos + k] - o[pos + k]) / vstd[k];
            err += e * e / count;
            d[pos + k] = 2.0 * e / (vstd[k] * count);
        }
    }
    grad.clear();
    engine.step_vjp(g, &dnext[..n], grad)?;
    let dims = g.dims();
    let finite = grad
        .attr
        .iter()
        .take(n)
        .all(|r| r[..dims.attr].iter().all(|v| v.is_finite()));
    if !finite {
        return Err(Error::OutputNotFinite { index: 0 });
    }
    Ok(err)
}

//! Adam (Kingma & Ba) on a flat parameter slice, with fixed-size moment buffers.

use crate::error::{Error, Result};

/// Adam's state for up to `K` parameters: first and second moments and the step count.
#[derive(Clone, Debug)]
pub struct Adam<const K: usize> {
    m: [f32; K],
    v: [f32; K],
    t: u32,
    /// Learning rate.
    pub lr: f32,
    /// First-moment decay (0.9).
    pub beta1: f32,
    /// Second-moment decay (0.999).
    pub beta2: f32,
    /// Denominator floor (1e-8).
    pub eps: f32,
}

impl<const K: usize> Adam<K> {
    /// Fresh moments, the usual betas, learning rate `lr`.
    pub const fn new(lr: f32) -> Self {
        Self {
            m: [0.0; K],
            v: [0.0; K],
            t: 0,
            lr,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
        }
    }

    /// Forgets the moments (a new problem).
    pub fn reset(&mut self) {
        self.m = [0.0; K];
        self.v = [0.0; K];
        self.t = 0;
    }

    /// One step: `p -= lr * m_hat / (sqrt(v_hat) + eps)` for the first `params.len()`
    /// parameters. A non-finite gradient is refused and nothing changes.
    pub fn step(&mut self, params: &mut [f32], grad: &[f32]) -> Result<()> {
        if params.len() > K || grad.len() != params.len() {
            return Err(Error::CallShape {
                what: "adam parameters",
                expected: K.min(grad.len()),
                found: params.len(),
            });
        }
        if let Some(i) = grad.iter().position(|g| !g.is_finite()) {
            return Err(Error::InputNotFinite { index: i });
        }
        self.t = self.t.saturating_add(1);
        let h = Hyper {
            lr: self.lr,
            beta1: self.beta1,
            beta2: self.beta2,
            eps: self.eps,
        };
        adam_update_with(params, grad, &mut self.m, &mut self.v, self.t as f32, &h);
        Ok(())
    }
}

/// Adam's hyper-parameters.
struct Hyper {
    lr: f32,
    beta1: f32,
    beta2: f32,
    eps: f32,
}

/// One Adam step with the usual betas (0.9, 0.999, eps 1e-8) at step count `t` (from 1)
/// over parallel slices: parameters, gradient, first and second moments.
pub(crate) fn adam_update(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], t: f32, lr: f32) {
    let h = Hyper {
        lr,
        beta1: 0.9,
        beta2: 0.999,
        eps: 1e-8,
    };
    adam_update_with(p, g, m, v, t, &h);
}

fn adam_update_with(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], t: f32, h: &Hyper) {
    let c1 = 1.0 - libm::powf(h.beta1, t);
    let c2 = 1.0 - libm::powf(h.beta2, t);
    for (((p, g), m), v) in p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
        *m = h.beta1 * *m + (1.0 - h.beta1) * g;
        *v = h.beta2 * *v + (1.0 - h.beta2) * g * g;
        let mh = *m / c1;
        let vh = *v / c2;
        *p -= h.lr * mh / (libm::sqrtf(vh) + h.eps);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Adam minimises a separable quadratic.
    #[test]
    fn adam_minimises_a_quadratic() {
        let mut a = Adam::<3>::new(0.1);
        let mut p = [3.0f32, -2.0, 0.5];
        let target = [1.0f32, 1.0, -1.0];
        for _ in 0..500 {
            let g: [f32; 3] = core::array::from_fn(|i| 2.0 * (p[i] - target[i]));
            a.step(&mut p, &g).unwrap();
        }
        for i in 0..3 {
            assert!((p[i] - target[i]).abs() < 1e-2, "{p:?}");
        }
        assert!(a.step(&mut p, &[f32::NAN, 0.0, 0.0]).is_err());
    }
}

//! The ground-truth Newton's cradle: balls on rigid pins, elastic contacts between neighbours.
//!
//! A purpose-built integrator, because a general rigid-body engine loses energy through the
//! chain (see the guide). Each ball is a pendulum angle `phi` (position
//! `anchor + L (sin phi, -cos phi)`), so the pin constraint holds exactly. One step follows
//! the order of the original scene's engine (Chipmunk 7): positions from the current
//! velocities, contact detection (overlap), bounce targets from the pre-step velocities,
//! gravity, then 10 sequential-impulse iterations over the contacts with accumulated,
//! non-negative impulses. The effective mass of a contact accounts for each ball moving
//! only along its tangent. Validated against the reference data: see `propnet
//! validate-scene --scene cradle`.

use super::CradleParams;
use std::vec;
use std::vec::Vec;

/// The cradle's state.
#[derive(Debug, Clone)]
pub struct Cradle {
    /// Parameters.
    pub params: CradleParams,
    /// Pendulum angle of each ball (0 = hanging; negative = to the left).
    pub phi: Vec<f64>,
    /// Angular velocity of each ball.
    pub omega: Vec<f64>,
}

struct Contact {
    i: usize,
    ti: f64,
    tj: f64,
    target: f64,
    acc: f64,
}

impl Cradle {
    /// At rest, except the left ball raised by `theta_deg` degrees to the left.
    pub fn new(params: CradleParams, theta_deg: f64) -> Self {
        let mut phi = vec![0.0; params.balls];
        if let Some(p) = phi.first_mut() {
            *p = -theta_deg.to_radians();
        }
        Self {
            omega: vec![0.0; params.balls],
            phi,
            params,
        }
    }

    /// Anchor of ball `k`.
    pub fn anchor(&self, k: usize) -> [f64; 2] {
        self.params.anchor(k)
    }

    /// Ball positions.
    pub fn positions(&self) -> Vec<[f64; 2]> {
        (0..self.params.balls)
            .map(|k| self.params.ball(k, self.phi[k]))
            .collect()
    }

    /// Total energy (kinetic + potential, relative to hanging), for checks.
    pub fn energy(&self) -> f64 {
        let p = &self.params;
        self.phi
            .iter()
            .zip(&self.omega)
            .map(|(&f, &w)| {
                0.5 * p.mass * (p.length * w).powi(2)
                    + p.mass * p.gravity * p.length * (1.0 - libm::cos(f))
            })
            .sum()
    }

    /// Advances one time step.
    pub fn step(&mut self) {
        let p = self.params;
        let (l, m, dt) = (p.length, p.mass, p.dt);
        for (f, w) in self.phi.iter_mut().zip(&self.omega) {
            *f += w * dt;
        }
        let pos = self.positions();
        let mut contacts = Vec::new();
        for i in 0..p.balls.saturating_sub(1) {
            let d = [pos[i + 1][0] - pos[i][0], pos[i + 1][1] - pos[i][1]];
            let dist = libm::sqrt(d[0] * d[0] + d[1] * d[1]);
            if dist < 2.0 * p.radius && dist > 0.0 {
                let n = [d[0] / dist, d[1] / dist];
                let t = |f: f64| [libm::cos(f), libm::sin(f)];
                let (a, b) = (t(self.phi[i]), t(self.phi[i + 1]));
                let ti = a[0] * n[0] + a[1] * n[1];
                let tj = b[0] * n[0] + b[1] * n[1];
                let vn = l * (self.omega[i + 1] * tj - self.omega[i] * ti);
                contacts.push(Contact {
                    i,
                    ti,
                    tj,
                    target: -p.restitution * vn.min(0.0),
                    acc: 0.0,
                });
            }
        }
        for (f, w) in self.phi.iter().zip(self.omega.iter_mut()) {
            *w -= p.gravity / l * libm::sin(*f) * dt;
        }
        for _ in 0..p.iterations {
            for c in &mut contacts {
                let vn = l * (self.omega[c.i + 1] * c.tj - self.omega[c.i] * c.ti);
                let k = (c.ti * c.ti + c.tj * c.tj) / m;
                if k <= 0.0 {
                    continue;
                }
                let new = (c.acc + (c.target - vn) / k).max(0.0);
                let dl = new - c.acc;
                c.acc = new;
                self.omega[c.i] -= dl * c.ti / (m * l);
                self.omega[c.i + 1] += dl * c.tj / (m * l);
            }
        }
    }

    /// Ball positions over `steps` steps, `(steps, balls, 2)` flattened, starting with the
    /// current state.
    pub fn rollout(&mut self, steps: usize) -> Vec<f32> {
        let mut out = Vec::with_capacity(steps * self.params.balls * 2);
        for t in 0..steps {
            if t > 0 {
                self.step();
            }
            for q in self.positions() {
                out.extend_from_slice(&[q[0] as f32, q[1] as f32]);
            }
        }
        out
    }

    /// The dataset layout of a rollout: `(steps, 2 * balls, 4)` — balls then anchors, each
    /// `[x, y, vx, vy]` with finite-difference velocities (0 at t = 0), as the reference data.
    pub fn to_states(&self, balls: &[f32], steps: usize) -> Vec<f32> {
        let nb = self.params.balls;
        let dt = self.params.dt as f32;
        let mut s = Vec::with_capacity(steps * 2 * nb * 4);
        for t in 0..steps {
            for k in 0..nb {
                let q = &balls[(t * nb + k) * 2..(t * nb + k) * 2 + 2];
                let v = if t == 0 {
                    [0.0, 0.0]
                } else {
                    let o = &balls[((t - 1) * nb + k) * 2..((t - 1) * nb + k) * 2 + 2];
                    [(q[0] - o[0]) / dt, (q[1] - o[1]) / dt]
                };
                s.extend_from_slice(&[q[0], q[1], v[0], v[1]]);
            }
            for k in 0..nb {
                let a = self.anchor(k);
                s.extend_from_slice(&[a[0] as f32, a[1] as f32, 0.0, 0.0]);
            }
        }
        s
    }
}

/// The right ball's highest `y` over `steps` steps of the ground-truth simulator released
/// from `theta_deg`.
pub fn true_peak(theta_deg: f64, steps: usize) -> f64 {
    let mut c = Cradle::new(CradleParams::default(), theta_deg);
    let nb = c.params.balls;
    let mut peak = f64::NEG_INFINITY;
    for _ in 0..steps {
        c.step();
        peak = peak.max(c.positions()[nb - 1][1]);
    }
    peak
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_impulse_crosses_the_chain_and_energy_is_kept() {
        let mut c = Cradle::new(CradleParams::default(), 45.0);
        let e0 = c.energy();
        let traj = c.rollout(1000);
        let right_peak = (0..1000)
            .map(|t| traj[(t * 5 + 4) * 2 + 1])
            .fold(f32::MIN, f32::max);
        let left_start = traj[1];
        // The right ball rises to (almost) the height the left ball started from.
        assert!(
            (right_peak - left_start).abs() < 1.0,
            "peak {right_peak} vs start {left_start}"
        );
        assert!(
            (c.energy() - e0).abs() / e0 < 1e-2,
            "energy {} -> {}",
            e0,
            c.energy()
        );
    }

    #[test]
    fn at_rest_it_stays_at_rest() {
        let mut c = Cradle::new(CradleParams::default(), 0.0);
        let p0 = c.positions();
        for _ in 0..100 {
            c.step();
        }
        assert_eq!(p0, c.positions());
    }
}

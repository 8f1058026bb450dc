//! The ground-truth rope: a chain of masses joined by damped springs to their neighbours and second
//! neighbours, the first mass pinned, pushed by impulses among two static cylinders.
//!
//! A purpose-built re-implementation of the original scene's engine (Chipmunk 7): each step
//! detects circle contacts (mass-mass, mass-cylinder) at the current positions, applies the
//! springs' impulses `(rest - dist) k dt`, then runs 10 sequential-impulse iterations over
//! the contacts (non-penetration with a separate bias velocity for position correction:
//! slop 0.1, bias `1 - 0.9^(60 dt)`, no restitution or friction) and the springs' damping
//! (Chipmunk's exact `1 - exp(-c dt k)` form); then the step's impulses are added and the
//! positions advance by `(v + v_bias) dt`. Validated against the reference data: the
//! velocity it predicts from a recorded state matches the recorded next velocity (see
//! `propnet validate-scene --scene rope`).

// The solver updates x/y components of several arrays in step; index loops read clearest.
#![allow(clippy::needless_range_loop)]

use super::RopeParams;
use crate::rng::Rng;
use std::vec;
use std::vec::Vec;

/// The rope's state.
#[derive(Debug, Clone)]
pub struct Rope {
    /// Parameters.
    pub params: RopeParams,
    /// Mass positions (mass 0 is pinned).
    pub pos: Vec<[f64; 2]>,
    /// Mass velocities (the solver's; the recorded velocity also includes the bias).
    pub vel: Vec<[f64; 2]>,
    /// Cylinder centres.
    pub cylinders: [[f64; 2]; 2],
    /// Cylinder radii.
    pub cyl_radius: [f64; 2],
}

struct Contact {
    i: usize,
    /// Second mass, or `None` for a cylinder (normal points from the cylinder to `i`).
    j: Option<usize>,
    n: [f64; 2],
    n_mass: f64,
    bias: f64,
    jn: f64,
    jb: f64,
}

struct Spring {
    i: usize,
    j: usize,
    n: [f64; 2],
    k: f64,
    coef: f64,
    target: f64,
}

fn sub(a: [f64; 2], b: [f64; 2]) -> [f64; 2] {
    [a[0] - b[0], a[1] - b[1]]
}

fn dot(a: [f64; 2], b: [f64; 2]) -> f64 {
    a[0] * b[0] + a[1] * b[1]
}

fn norm(a: [f64; 2]) -> f64 {
    libm::sqrt(dot(a, a))
}

impl Rope {
    /// A rope from explicit positions and velocities.
    pub fn new(
        params: RopeParams,
        pos: Vec<[f64; 2]>,
        vel: Vec<[f64; 2]>,
        cylinders: [[f64; 2]; 2],
        cyl_radius: [f64; 2],
    ) -> Self {
        Self {
            params,
            pos,
            vel,
            cylinders,
            cyl_radius,
        }
    }

    fn inv_mass(&self, i: usize) -> f64 {
        if i == 0 {
            0.0
        } else {
            1.0 / self.params.mass
        }
    }

    /// Advances one step with `impulses[i]` applied to mass `i` (mass 0 ignores them);
    /// returns the recorded velocities (displacement / dt) of this step.
    pub fn step(&mut self, impulses: &[[f64; 2]]) -> Vec<[f64; 2]> {
        let p = self.params;
        let m = p.masses;
        let dt = p.dt;
        let mut v = self.vel.clone();
        v[0] = [0.0, 0.0];
        let mut vb = vec![[0.0f64; 2]; m];
        let mut contacts = Vec::new();
        for i in 0..m {
            for j in i + 1..m {
                let d = sub(self.pos[j], self.pos[i]);
                let dist = norm(d);
                let k = self.inv_mass(i) + self.inv_mass(j);
                if dist < 2.0 * p.radius && dist > 0.0 && k > 0.0 {
                    let pen = dist - 2.0 * p.radius;
                    contacts.push(Contact {
                        i,
                        j: Some(j),
                        n: [d[0] / dist, d[1] / dist],
                        n_mass: 1.0 / k,
                        bias: -p.bias * (pen + p.slop).min(0.0) / dt,
                        jn: 0.0,
                        jb: 0.0,
                    });
                }
            }
            for c in 0..2 {
                let d = sub(self.pos[i], self.cylinders[c]);
                let dist = norm(d);
                let k = self.inv_mass(i);
                if dist < p.radius + self.cyl_radius[c] && dist > 0.0 && k > 0.0 {
                    let pen = dist - p.radius - self.cyl_radius[c];
                    contacts.push(Contact {
                        i,
                        j: None,
                        n: [d[0] / dist, d[1] / dist],
                        n_mass: 1.0 / k,
                        bias: -p.bias * (pen + p.slop).min(0.0) / dt,
                        jn: 0.0,
                        jb: 0.0,
                    });
                }
            }
        }
        let mut springs = Vec::new();
        for (hop, rest) in [(1usize, p.rest), (2, 2.0 * p.rest)] {
            for i in 0..m.saturating_sub(hop) {
                let j = i + hop;
                let d = sub(self.pos[j], self.pos[i]);
                let dist = norm(d).max(1e-12);
                let n = [d[0] / dist, d[1] / dist];
                let k = self.inv_mass(i) + self.inv_mass(j);
                let js = (rest - dist) * p.stiffness * dt;
                let (ii, ij) = (self.inv_mass(i), self.inv_mass(j));
                for c in 0..2 {
                    v[i][c] -= n[c] * js * ii;
                    v[j][c] += n[c] * js * ij;
                }
                springs.push(Spring {
                    i,
                    j,
                    n,
                    k,
                    coef: 1.0 - libm::exp(-p.damping * dt * k),
                    target: 0.0,
                });
            }
        }
        for _ in 0..p.iterations {
            for c in &mut contacts {
                let ii = self.inv_mass(c.i);
                let (vrn, vbn) = match c.j {
                    Some(j) => (dot(sub(v[j], v[c.i]), c.n), dot(sub(vb[j], vb[c.i]), c.n)),
                    None => (dot(v[c.i], c.n), dot(vb[c.i], c.n)),
                };
                let new_b = (c.jb + (c.bias - vbn) * c.n_mass).max(0.0);
                let db = new_b - c.jb;
                c.jb = new_b;
                let new_n = (c.jn - vrn * c.n_mass).max(0.0);
                let dn = new_n - c.jn;
                c.jn = new_n;
                for k in 0..2 {
                    match c.j {
                        Some(j) => {
                            let ij = self.inv_mass(j);
                            vb[c.i][k] -= c.n[k] * db * ii;
                            vb[j][k] += c.n[k] * db * ij;
                            v[c.i][k] -= c.n[k] * dn * ii;
                            v[j][k] += c.n[k] * dn * ij;
                        }
                        None => {
                            vb[c.i][k] += c.n[k] * db * ii;
                            v[c.i][k] += c.n[k] * dn * ii;
                        }
                    }
                }
            }
            for s in &mut springs {
                let vrn = dot(sub(v[s.j], v[s.i]), s.n);
                let vd = (s.target - vrn) * s.coef;
                s.target = vrn + vd;
                let jd = vd / s.k;
                let (ii, ij) = (self.inv_mass(s.i), self.inv_mass(s.j));
                for k in 0..2 {
                    v[s.i][k] -= s.n[k] * jd * ii;
                    v[s.j][k] += s.n[k] * jd * ij;
                }
            }
        }
        let mut recorded = vec![[0.0; 2]; m];
        for i in 1..m {
            let a = impulses.get(i).copied().unwrap_or([0.0, 0.0]);
            for k in 0..2 {
                v[i][k] += a[k] * self.inv_mass(i);
                recorded[i][k] = v[i][k] + vb[i][k];
                self.pos[i][k] += recorded[i][k] * dt;
            }
        }
        v[0] = [0.0, 0.0];
        self.vel = v;
        recorded
    }

    /// Kinetic energy plus the springs' potential energy.
    pub fn energy(&self) -> f64 {
        let p = &self.params;
        let ke: f64 = self
            .vel
            .iter()
            .skip(1)
            .map(|v| 0.5 * p.mass * dot(*v, *v))
            .sum();
        let mut pe = 0.0;
        for (hop, rest) in [(1usize, p.rest), (2, 2.0 * p.rest)] {
            for i in 0..p.masses.saturating_sub(hop) {
                let d = norm(sub(self.pos[i + hop], self.pos[i])) - rest;
                pe += 0.5 * p.stiffness * d * d;
            }
        }
        ke + pe
    }

    /// Draws this step's impulses: the cumulative sum along the rope of independent
    /// N(0, impulse_std^2) increments (so the free end moves most), as the reference data.
    pub fn random_impulses(&self, rng: &mut Rng) -> Vec<[f64; 2]> {
        let s = self.params.impulse_std;
        let mut acc = [0.0; 2];
        (0..self.params.masses)
            .map(|_| {
                acc[0] += s * rng.normal();
                acc[1] += s * rng.normal();
                acc
            })
            .collect()
    }

    /// The authors' protocol's impulses: on mass k the running sum along the rope of
    /// U(-[`AUTHORS_FORCE`](super::AUTHORS_FORCE), ..) per coordinate.
    pub fn authors_impulses(&self, rng: &mut Rng) -> Vec<[f64; 2]> {
        let f = super::AUTHORS_FORCE;
        let mut acc = [0.0; 2];
        (0..self.params.masses)
            .map(|_| {
                acc[0] += rng.uniform(-f, f);
                acc[1] += rng.uniform(-f, f);
                acc
            })
            .collect()
    }

    /// A random scene: mass 0 at U(275, 325)^2, the rope laid out from it in a random
    /// direction turning by U(-bend, bend) at every mass, cylinders at U(150, 450)^2 with radii U(30, 60) not touching the rope, then
    /// `warmup` steps of random impulses.
    pub fn random(params: RopeParams, rng: &mut Rng, warmup: usize) -> Self {
        loop {
            let origin = [rng.uniform(275.0, 325.0), rng.uniform(275.0, 325.0)];
            let mut ang = rng.uniform(0.0, 2.0 * core::f64::consts::PI);
            let mut pos = vec![origin];
            for _ in 1..params.masses {
                let q = pos[pos.len() - 1];
                pos.push([
                    q[0] + params.rest * libm::cos(ang),
                    q[1] + params.rest * libm::sin(ang),
                ]);
                ang += rng.uniform(-params.bend, params.bend);
            }
            let Some(mut rope) =
                Self::with_cylinders(params, pos, vec![[0.0; 2]; params.masses], rng, 1)
            else {
                continue;
            };
            for _ in 0..warmup {
                let a = rope.random_impulses(rng);
                rope.step(&a);
            }
            return rope;
        }
    }

    /// A rope at the given positions and velocities with two cylinders drawn at
    /// U(150, 450)^2 with radii U(30, 60), redrawn until neither touches the rope; `None`
    /// when `tries` draws all touched it.
    pub fn with_cylinders(
        params: RopeParams,
        pos: Vec<[f64; 2]>,
        vel: Vec<[f64; 2]>,
        rng: &mut Rng,
        tries: usize,
    ) -> Option<Self> {
        for _ in 0..tries {
            let cylinders = [
                [rng.uniform(150.0, 450.0), rng.uniform(150.0, 450.0)],
                [rng.uniform(150.0, 450.0), rng.uniform(150.0, 450.0)],
            ];
            let cyl_radius = [rng.uniform(30.0, 60.0), rng.uniform(30.0, 60.0)];
            let clear = pos.iter().all(|q| {
                (0..2).all(|c| norm(sub(*q, cylinders[c])) > cyl_radius[c] + params.radius)
            });
            if clear {
                return Some(Self::new(params, pos, vel, cylinders, cyl_radius));
            }
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rope::RopeParams;

    #[test]
    fn a_rope_at_rest_stays_at_rest_and_the_pin_holds() {
        let p = RopeParams::default();
        let pos: Vec<[f64; 2]> = (0..p.masses)
            .map(|i| [300.0 + 10.0 * i as f64, 300.0])
            .collect();
        let mut r = Rope::new(
            p,
            pos.clone(),
            vec![[0.0; 2]; p.masses],
            [[100.0, 100.0], [500.0, 500.0]],
            [30.0, 30.0],
        );
        for _ in 0..50 {
            r.step(&vec![[0.0; 2]; p.masses]);
        }
        for (a, b) in r.pos.iter().zip(&pos) {
            assert!((a[0] - b[0]).abs() < 1e-9 && (a[1] - b[1]).abs() < 1e-9);
        }
    }

    #[test]
    fn impulses_move_the_rope_and_springs_pull_it_back() {
        // Cylinders far away and no mass-mass contacts (radius 0): springs and damping alone.
        let p = RopeParams {
            radius: 0.0,
            ..RopeParams::default()
        };
        let mut rng = Rng::new(3);
        let pos: Vec<[f64; 2]> = (0..p.masses)
            .map(|i| [300.0 + 10.0 * i as f64, 300.0])
            .collect();
        let mut r = Rope::new(
            p,
            pos,
            vec![[0.0; 2]; p.masses],
            [[-500.0, 0.0], [1000.0, 0.0]],
            [30.0, 30.0],
        );
        for _ in 0..30 {
            let a = r.random_impulses(&mut rng);
            r.step(&a);
        }
        let pin = r.pos[0];
        assert!(
            r.pos.iter().skip(1).any(|q| (q[1] - 300.0).abs() > 1.0),
            "impulses moved the rope"
        );
        let energy = |r: &Rope| r.energy();
        for _ in 0..50 {
            r.step(&vec![[0.0; 2]; p.masses]);
        }
        // Without impulses the springs' damping only removes energy (a spinning rope keeps
        // its angular momentum: there is no friction and no gravity). Contact position
        // correction can add energy, as in the original engine; it is not tested here.
        let e50 = energy(&r);
        for _ in 0..50 {
            r.step(&vec![[0.0; 2]; p.masses]);
        }
        assert!(
            energy(&r) <= e50 * 1.001,
            "energy grew {e50} -> {}",
            energy(&r)
        );
        assert_eq!(r.pos[0], pin);
        for i in 0..p.masses - 1 {
            let d = norm(sub(r.pos[i + 1], r.pos[i]));
            assert!(d > 5.0 && d < 25.0, "spring {i} at {d}");
        }
    }
}

//! The ground-truth box pushing: 20 boxes (30 × 30, mass 1, friction 0.6) dropped as a pile on the ground and
//! pushed by a thin vertical pusher moving along x, simulated with rapier2d
//! (`enhanced-determinism`). A top-down camera sees a box when no other box's centre is
//! higher within |dx| < 18.
//!
//! The layout follows the reference data (`box_train`): boxes rest at y ≈ 24.9 (ground top at
//! 10), angles are wrapped to [0, 2π), the pusher starts at x = 500 and moves by
//! `x_{t+1} = x_t + xdot_{t+1} dt` with `xdot ~ U(-600, 100)` per step; recorded velocities
//! (linear and angular) are finite differences of the recorded positions and wrapped angles.

use super::BoxParams;
use crate::rng::Rng;

use rapier2d::prelude::*;
use std::vec::Vec;

/// A box-pushing scene.
pub struct BoxScene {
    /// Parameters.
    pub params: BoxParams,
    world: PhysicsWorld,
    boxes: Vec<RigidBodyHandle>,
    pusher: RigidBodyHandle,
    /// Pusher's x.
    pub pusher_x: f32,
    last: Vec<[f32; 3]>,
}

/// Wraps an angle to [0, 2π).
fn wrap(a: f32) -> f32 {
    let t = core::f32::consts::TAU;
    let w = a.rem_euclid(t);
    if w >= t {
        0.0
    } else {
        w
    }
}

impl BoxScene {
    /// A random pile: boxes dropped one above the other at random x and angle, settled for
    /// `params.settle` steps with the pusher at rest at its start.
    pub fn random(params: BoxParams, rng: &mut Rng) -> Self {
        let mut world = PhysicsWorld::new();
        world.gravity = Vector::new(0.0, params.gravity);
        world.integration_parameters.dt = params.dt;
        world.integration_parameters.length_unit = 2.0 * params.half;
        world.insert(
            RigidBodyBuilder::fixed().translation(Vector::new(0.0, params.ground - 100.0)),
            ColliderBuilder::cuboid(5000.0, 100.0).friction(params.friction),
        );
        let area = 4.0 * params.half * params.half;
        // Non-overlapping drop points (circumscribed circles apart), by rejection.
        let r = params.half * core::f32::consts::SQRT_2;
        let mut pts: Vec<[f32; 2]> = Vec::new();
        let mut tries = 0;
        while pts.len() < params.boxes {
            let [x0, x1, y0, y1] = params.spawn;
            let p = [
                rng.uniform_f32(x0, x1),
                params.ground + rng.uniform_f32(y0, y1) + r,
            ];
            tries += 1;
            // After many rejections the rectangle is too full: stack above it instead.
            let p = if tries > 10_000 {
                [p[0], params.ground + y1 + 2.0 * r * (pts.len() + 1) as f32]
            } else {
                p
            };
            if pts
                .iter()
                .all(|q| (q[0] - p[0]).hypot(q[1] - p[1]) > 2.0 * r)
            {
                pts.push(p);
            }
        }
        let boxes = pts
            .iter()
            .map(|&[x, y]| {
                let a = rng.uniform_f32(0.0, core::f32::consts::TAU);
                world
                    .insert(
                        RigidBodyBuilder::dynamic()
                            .translation(Vector::new(x, y))
                            .rotation(a),
                        ColliderBuilder::cuboid(params.half, params.half)
                            .density(params.mass / area)
                            .friction(params.friction),
                    )
                    .0
            })
            .collect();
        let (ph, pv) = (params.pusher_half[0], params.pusher_half[1]);
        // Kinematic: moved by position each step, pushes boxes and is not pushed.
        let pusher = world
            .insert(
                RigidBodyBuilder::kinematic_position_based()
                    .translation(Vector::new(params.pusher_x0, params.ground + pv + 1.0)),
                ColliderBuilder::cuboid(ph, pv).friction(params.friction),
            )
            .0;
        let mut s = Self {
            params,
            world,
            boxes,
            pusher,
            pusher_x: params.pusher_x0,
            last: Vec::new(),
        };
        for _ in 0..params.settle {
            s.world.step();
        }
        s.last = s.poses();
        s
    }

    /// Every box's `[x, y, angle]` (angle wrapped to [0, 2π)).
    pub fn poses(&self) -> Vec<[f32; 3]> {
        self.boxes
            .iter()
            .map(|h| {
                let b = &self.world.bodies[*h];
                let t = b.translation();
                [t.x, t.y, wrap(b.rotation().angle())]
            })
            .collect()
    }

    /// Advances one step with the pusher at velocity `xdot` (its x moves by `xdot dt`);
    /// returns the recorded states `[x, y, angle, vx, vy, w]` with
    /// finite-difference velocities of the recorded (wrapped) poses.
    pub fn step(&mut self, xdot: f32) -> Vec<[f32; 6]> {
        self.pusher_x += xdot * self.params.dt;
        let pv = self.params.pusher_half[1];
        let target = Vector::new(self.pusher_x, self.params.ground + pv + 1.0);
        self.world.bodies[self.pusher].set_next_kinematic_translation(target);
        self.world.step();
        let now = self.poses();
        let dt = self.params.dt;
        let out = now
            .iter()
            .zip(&self.last)
            .map(|(p, q)| {
                [
                    p[0],
                    p[1],
                    p[2],
                    (p[0] - q[0]) / dt,
                    (p[1] - q[1]) / dt,
                    (p[2] - q[2]) / dt,
                ]
            })
            .collect();
        self.last = now;
        out
    }

    /// The current states with zero velocities (the first recorded step).
    pub fn states_at_rest(&self) -> Vec<[f32; 6]> {
        self.last
            .iter()
            .map(|p| [p[0], p[1], p[2], 0.0, 0.0, 0.0])
            .collect()
    }

    /// Which boxes a top-down camera sees: no other centre higher within |dx| < occlusion_dx.
    pub fn visible(&self, states: &[[f32; 6]]) -> Vec<bool> {
        let d = self.params.occlusion_dx;
        states
            .iter()
            .enumerate()
            .map(|(i, s)| {
                !states
                    .iter()
                    .enumerate()
                    .any(|(j, o)| j != i && (o[0] - s[0]).abs() < d && o[1] > s[1])
            })
            .collect()
    }

    /// A pusher velocity for one step, `U(xdot[0], xdot[1])`.
    pub fn random_xdot(&self, rng: &mut Rng) -> f32 {
        rng.uniform_f32(self.params.xdot[0], self.params.xdot[1])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Seeded scenes are reproducible bit for bit; boxes rest above the ground; the top of
    /// the pile is visible and covered boxes are not; the pusher moves by xdot dt.
    #[test]
    fn box_scene_is_seeded_and_physical() {
        let run = |seed: u64| {
            let mut rng = Rng::new(seed);
            let mut s = BoxScene::random(BoxParams::default(), &mut rng);
            let mut out = Vec::new();
            for t in 0..30 {
                let xdot = if t == 0 { 0.0 } else { s.random_xdot(&mut rng) };
                let x0 = s.pusher_x;
                let st = s.step(xdot);
                assert!((s.pusher_x - (x0 + xdot * 0.02)).abs() < 1e-4);
                let vis = s.visible(&st);
                let nv = vis.iter().filter(|v| **v).count();
                assert!((1..20).contains(&nv), "{nv} visible");
                // The highest box is always visible.
                let top = (0..st.len())
                    .max_by(|&a, &b| st[a][1].total_cmp(&st[b][1]))
                    .unwrap();
                assert!(vis[top]);
                for r in &st {
                    assert!(
                        r[1] > 10.0 && (0.0..core::f32::consts::TAU).contains(&r[2]),
                        "{r:?}"
                    );
                }
                out.extend(st.iter().flatten().map(|v| v.to_bits()));
            }
            out
        };
        assert_eq!(run(4), run(4));
        assert_ne!(run(4), run(5));
    }
}

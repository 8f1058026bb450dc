//! Distillation data: a teacher model's own rollouts in the reference layout, so that a
//! student trained on them (`propnet train`, unchanged) learns the teacher's function.
//!
//! Every step of a teacher rollout is the teacher's output on the step before, so the
//! one-step (and the unrolled) loss on such a dataset has the teacher's outputs as targets, on
//! the states the teacher visits. The starts, attributes and actions are a dataset's
//! (generated ones: as many as wanted), so the student sees far more states than the
//! recorded datasets hold.

use crate::dataset::{parallel_map, OutTensor};
use crate::error::{HostError, Result};
use crate::run::position_mse;
use crate::scene::RopeGraph;
use crate::train::data::Rollouts;
use crate::train::{model_rollout, model_rollouts_from};
use propnet_core::Model;

/// A teacher's rollouts of a dataset and how they compare with it.
#[derive(Debug, Clone)]
pub struct Distilled {
    /// The teacher's rollouts: the source's layout, states replaced, the rollouts dropped
    /// (see `dropped`) left out.
    pub data: Rollouts,
    /// Per source rollout, the teacher's position MSE against the source (infinite where it
    /// diverged), in source order.
    pub mse: Vec<f64>,
    /// Source rollouts left out: the teacher diverged, or its MSE was above the limit.
    pub dropped: usize,
}

/// Rolls `teacher` out over every rollout of `source` (its starts, attributes and actions;
/// all cores) and keeps the rollouts whose position MSE against the source is finite and, with
/// `max_mse`, at most that: a teacher far off the scene would teach its failures.
pub fn teacher_rollouts(
    teacher: &Model<'_>,
    source: &Rollouts,
    graph: RopeGraph,
    max_mse: Option<f64>,
    bar: &indicatif::ProgressBar,
) -> Result<Distilled> {
    let per = source.t * source.n * 4;
    let runs = parallel_map(source.b, bar, |r| {
        let traj = model_rollout(teacher, source, r, source.t, graph).ok()?;
        let ok = traj.len() == per && traj.iter().all(|v| v.is_finite());
        ok.then_some(traj)
    });
    let (mut states, mut attrs, mut actions) = (Vec::new(), Vec::new(), Vec::new());
    let mut mse = Vec::with_capacity(source.b);
    let mut kept = 0;
    for (r, traj) in runs.into_iter().enumerate() {
        let Some(traj) = traj else {
            mse.push(f64::INFINITY);
            continue;
        };
        let m = position_mse(&traj, &source.states[r * per..(r + 1) * per], 4, 2);
        mse.push(m);
        if max_mse.is_some_and(|lim| m > lim) {
            continue;
        }
        states.extend_from_slice(&traj);
        attrs.extend_from_slice(source.attrs_of(r));
        actions.extend_from_slice(source.actions_of(r));
        kept += 1;
    }
    if kept == 0 {
        return Err(HostError::Input(
            "the teacher kept none of the source's rollouts".into(),
        ));
    }
    Ok(Distilled {
        data: Rollouts {
            scene: source.scene,
            b: kept,
            t: source.t,
            n: source.n,
            states,
            attrs,
            actions,
        },
        mse,
        dropped: source.b - kept,
    })
}

/// The teacher's one-step outputs on the states of `source`: for every rollout and every
/// `every`-th step `t` (`every` ≥ 1, `t` < T − 1), a two-step rollout whose first state is the
/// source's at `t` and whose second is the teacher's step from it (all cores). The states
/// stay the scene's; only the targets are the teacher's. Steps where the teacher's output is
/// not finite are left out; the second value counts them.
pub fn teacher_steps(
    teacher: &Model<'_>,
    source: &Rollouts,
    graph: RopeGraph,
    every: usize,
    bar: &indicatif::ProgressBar,
) -> Result<(Rollouts, usize)> {
    if every == 0 || source.t < 2 {
        return Err(HostError::Input(format!(
            "teacher steps: every {every} of {} steps",
            source.t
        )));
    }
    let starts: Vec<usize> = (0..source.t - 1).step_by(every).collect();
    let runs = parallel_map(source.b, bar, |r| {
        model_rollouts_from(teacher, source, r, &starts, 2, graph)
    });
    let arow = source.n * 2;
    let (mut states, mut attrs, mut actions) = (Vec::new(), Vec::new(), Vec::new());
    let (mut kept, mut dropped) = (0, 0);
    for (r, outs) in runs.into_iter().enumerate() {
        for (&t, out) in starts.iter().zip(outs?) {
            let Some(out) = out.ok().filter(|o| o.iter().all(|v| v.is_finite())) else {
                dropped += 1;
                continue;
            };
            // The first state is the source's at t (the rollout's start), the second the
            // teacher's step from it.
            states.extend_from_slice(&out);
            attrs.extend_from_slice(source.attrs_of(r));
            if let Some(a) = source.actions_of(r).get(t * arow..(t + 2) * arow) {
                actions.extend_from_slice(a);
            }
            kept += 1;
        }
    }
    if kept == 0 {
        return Err(HostError::Input(
            "the teacher gave no finite step on the source".into(),
        ));
    }
    let data = Rollouts {
        scene: source.scene,
        b: kept,
        t: 2,
        n: source.n,
        states,
        attrs,
        actions,
    };
    Ok((data, dropped))
}

/// `data` as the tensors of the reference layout: `states (B, T, n, 4)`, `attrs (B, n, A)`,
/// and `actions (B, T, n, 2)` where the scene has them; what `Rollouts::load` reads back.
pub fn tensors(data: &Rollouts) -> Vec<OutTensor> {
    let a = data.scene.dims().attr;
    let mut t = vec![
        OutTensor::f32("states", vec![data.b, data.t, data.n, 4], &data.states),
        OutTensor::f32("attrs", vec![data.b, data.n, a], &data.attrs),
    ];
    if !data.actions.is_empty() {
        t.push(OutTensor::f32(
            "actions",
            vec![data.b, data.t, data.n, 2],
            &data.actions,
        ));
    }
    t
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::blobio::AlignedBlob;
    use crate::dataset::{generate_cradle, write_safetensors};
    use crate::scene::Scene;

    /// A shipped blob of `models/` (in the repository, so no data is needed).
    fn shipped(name: &str) -> AlignedBlob {
        let p = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../models")
            .join(name);
        AlignedBlob::read(&p).unwrap()
    }

    fn cradle_source(dir: &std::path::Path, rollouts: usize) -> Rollouts {
        let p = dir.join("c.safetensors");
        write_safetensors(&p, &generate_cradle(rollouts, 5, false).unwrap()).unwrap();
        Rollouts::load(&p, Scene::Cradle).unwrap()
    }

    /// Rollout `r` of `data` at steps `t` and `t + 1`, as a dataset of one two-step rollout.
    fn two_steps(data: &Rollouts, r: usize, t: usize) -> Rollouts {
        let row = data.n * 4;
        let o = (r * data.t + t) * row;
        let actions = match data.actions_of(r) {
            [] => Vec::new(),
            a => a[t * data.n * 2..(t + 2) * data.n * 2].to_vec(),
        };
        Rollouts {
            scene: data.scene,
            b: 1,
            t: 2,
            n: data.n,
            states: data.states[o..o + 2 * row].to_vec(),
            attrs: data.attrs_of(r).to_vec(),
            actions,
        }
    }

    /// Rollout `r` of `d` from its step `t` on, as a dataset of one rollout.
    fn from_step(d: &Rollouts, r: usize, t: usize) -> Rollouts {
        let per = d.t * d.n * 4;
        Rollouts {
            b: 1,
            t: d.t - t,
            states: d.states[r * per + t * d.n * 4..(r + 1) * per].to_vec(),
            attrs: d.attrs_of(r).to_vec(),
            actions: Vec::new(),
            ..*d
        }
    }

    #[test]
    fn every_teacher_step_is_the_teachers_output_on_the_step_before() {
        let dir = tempfile::tempdir().unwrap();
        let src = cradle_source(dir.path(), 2);
        let blob = shipped("cradle-mcu.pnb");
        let teacher = blob.model().unwrap();
        let bar = indicatif::ProgressBar::hidden();
        let d = teacher_rollouts(&teacher, &src, RopeGraph::Full, None, &bar).unwrap();
        assert_eq!((d.data.b, d.dropped), (2, 0));
        // Written and read back, the dataset is the teacher's rollouts.
        let p = dir.path().join("t.safetensors");
        write_safetensors(&p, &tensors(&d.data)).unwrap();
        let back = Rollouts::load(&p, Scene::Cradle).unwrap();
        assert_eq!((back.b, back.t, back.n), (2, src.t, src.n));
        assert_eq!(back.states, d.data.states);
        assert_eq!(back.attrs, src.attrs);
        // Step t + 1 of each rollout is one teacher step from step t: the teacher's own
        // rollout started at step t gives the recorded next state bit for bit.
        let row = back.n * 4;
        for r in 0..2 {
            assert_eq!(back.state(r, 0, 0), src.state(r, 0, 0));
            for t in [0, 137, 998] {
                let two = model_rollout(&teacher, &from_step(&back, r, t), 0, 2, RopeGraph::Full)
                    .unwrap();
                let o = ((r * back.t) + t + 1) * row;
                assert_eq!(two[row..], back.states[o..o + row]);
            }
        }
        // They are the teacher's, not the scene's: the balls end elsewhere.
        assert!(
            d.mse.iter().all(|&m| m > 0.0 && m.is_finite()),
            "{:?}",
            d.mse
        );
    }

    #[test]
    fn teacher_steps_pair_the_scenes_states_with_the_teachers_outputs() {
        let dir = tempfile::tempdir().unwrap();
        let src = cradle_source(dir.path(), 2);
        let blob = shipped("cradle-mcu.pnb");
        let teacher = blob.model().unwrap();
        let bar = indicatif::ProgressBar::hidden();
        let (d, dropped) = teacher_steps(&teacher, &src, RopeGraph::Full, 100, &bar).unwrap();
        // Steps 0, 100, ..., 900 of each rollout (998 is the last with a successor).
        assert_eq!((d.b, d.t, dropped), (20, 2, 0));
        let row = src.n * 4;
        let p = dir.path().join("s.safetensors");
        write_safetensors(&p, &tensors(&d)).unwrap();
        let back = Rollouts::load(&p, Scene::Cradle).unwrap();
        assert_eq!(back.states, d.states);
        let mut engine_out = Vec::new();
        for (k, (r, t)) in (0..2)
            .flat_map(|r| (0..10).map(move |j| (r, 100 * j)))
            .enumerate()
        {
            // The first state is the scene's at t ...
            let o = (r * src.t + t) * row;
            assert_eq!(
                back.states[2 * k * row..(2 * k + 1) * row],
                src.states[o..o + row]
            );
            // ... the second the teacher's step from it, not the scene's next state.
            let two =
                model_rollout(&teacher, &two_steps(&src, r, t), 0, 2, RopeGraph::Full).unwrap();
            assert_eq!(
                back.states[(2 * k + 1) * row..(2 * k + 2) * row],
                two[row..]
            );
            engine_out.push(two[row..] != src.states[o + row..o + 2 * row]);
        }
        assert!(engine_out.iter().all(|&d| d));
        assert!(teacher_steps(&teacher, &src, RopeGraph::Full, 0, &bar).is_err());
    }

    #[test]
    fn rope_teacher_steps_keep_the_steps_actions_and_attributes() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("r.safetensors");
        let t = crate::dataset::generate_rope(2, 9, 15, None, false).unwrap();
        write_safetensors(&p, &t).unwrap();
        let src = Rollouts::load(&p, Scene::Rope).unwrap();
        let blob = shipped("rope-mcu.pnb");
        let teacher = blob.model().unwrap();
        let graph = crate::scene::rope_graph_for(&teacher, Scene::Rope, None).unwrap();
        let bar = indicatif::ProgressBar::hidden();
        let (d, dropped) = teacher_steps(&teacher, &src, graph, 10, &bar).unwrap();
        assert_eq!((d.b, d.t, d.n, dropped), (20, 2, src.n, 0));
        let (row, arow) = (src.n * 4, src.n * 2);
        for k in 0..d.b {
            let (r, t) = (k / 10, 10 * (k % 10));
            let o = (r * src.t + t) * row;
            assert_eq!(
                d.states[2 * k * row..(2 * k + 1) * row],
                src.states[o..o + row]
            );
            let a = &src.actions_of(r)[t * arow..(t + 2) * arow];
            assert_eq!(d.actions_of(k), a);
            assert_eq!(d.attrs_of(k), src.attrs_of(r));
            // The teacher pushed by step t's impulses: its step differs from the scene's, and
            // is the bits of a fresh engine's step on that pair alone.
            assert_ne!(
                d.states[(2 * k + 1) * row..(2 * k + 2) * row],
                src.states[o + row..o + 2 * row]
            );
            let two = model_rollout(&teacher, &two_steps(&src, r, t), 0, 2, graph).unwrap();
            assert_eq!(d.states[(2 * k + 1) * row..(2 * k + 2) * row], two[row..]);
        }
    }

    #[test]
    fn rollouts_above_the_limit_are_dropped_and_counted() {
        let dir = tempfile::tempdir().unwrap();
        let src = cradle_source(dir.path(), 3);
        let blob = shipped("cradle-mcu.pnb");
        let teacher = blob.model().unwrap();
        let bar = indicatif::ProgressBar::hidden();
        let all = teacher_rollouts(&teacher, &src, RopeGraph::Full, None, &bar).unwrap();
        let mut sorted = all.mse.clone();
        sorted.sort_by(f64::total_cmp);
        assert!(sorted[0] < sorted[1], "{sorted:?}");
        // A limit between the lowest and the next keeps exactly the closest rollout.
        let lim = 0.5 * (sorted[0] + sorted[1]);
        let one = teacher_rollouts(&teacher, &src, RopeGraph::Full, Some(lim), &bar).unwrap();
        assert_eq!((one.data.b, one.dropped), (1, 2));
        assert_eq!(one.mse, all.mse);
        let best = all.mse.iter().position(|&m| m == sorted[0]).unwrap();
        let per = src.t * src.n * 4;
        assert_eq!(
            one.data.states,
            all.data.states[best * per..(best + 1) * per]
        );
        // A limit below every rollout keeps none: an error, not an empty dataset.
        assert!(teacher_rollouts(&teacher, &src, RopeGraph::Full, Some(-1.0), &bar).is_err());
    }
}

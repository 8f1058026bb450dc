//! One-step error of a rope or cradle blob on a dataset: `onestep BLOB DATA FROM TO` prints
//! the mean |v_pred - v_next| / std_v (the training loss's units, L1) and the raw velocity
//! MSE over rollouts FROM..TO, every step predicted from the recorded state.
use propnet_train::run::{apply_drive, with_engine, Drive, ROPE_F};
use propnet_train::scene::{self, ROPE_N, ROPE_R};
use propnet_train::tensors::TensorFile;

fn main() {
    let a: Vec<String> = std::env::args().collect();
    assert!(a.len() == 5, "usage: onestep BLOB DATA FROM TO");
    let blob = propnet_train::blobio::AlignedBlob::read(a[1].as_ref()).expect("blob");
    let model = blob.model().expect("model");
    let f = TensorFile::read(a[2].as_ref()).expect("data");
    let (from, to): (usize, usize) = (a[3].parse().unwrap(), a[4].parse().unwrap());
    let st = f.get("states").unwrap();
    let (t_len, n) = (st.shape[1], st.shape[2]);
    let states = &st.data;
    let actions = &f.get("actions").unwrap().data;
    let attrs = &f.get("attrs").unwrap().data;
    let vstd: Vec<f32> = model.spec().norm.state[2..4]
        .iter()
        .map(|s| s.std)
        .collect();
    eprintln!("norm {:?}", model.spec().norm);
    let (l1, mse, count) = with_engine::<ROPE_N, ROPE_R, ROPE_F, _>(model, |e| {
        let mut g = scene::rope_graph(n - 2, scene::RopeGraph::Full)?;
        let (mut l1, mut mse, mut count) = (0f64, 0f64, 0usize);
        for b in from..to {
            let drive = Drive {
                attrs: &attrs[b * n * 3..(b + 1) * n * 3],
                attr_per_step: false,
                actions: &actions[b * t_len * n * 2..(b + 1) * t_len * n * 2],
            };
            for t in 0..t_len - 1 {
                let base = (b * t_len + t) * n * 4;
                for i in 0..n {
                    g.set_state(i, &states[base + i * 4..base + i * 4 + 4])?;
                }
                apply_drive(&mut g, &drive, t)?;
                let mut next = vec![[0f32; 8]; n];
                e.predict_next(&g, &mut next)?;
                let nb = base + n * 4;
                for i in 0..n {
                    for k in 0..2 {
                        let d = (next[i][2 + k] - states[nb + i * 4 + 2 + k]) as f64;
                        l1 += d.abs() / vstd[k] as f64;
                        mse += d * d;
                        count += 1;
                    }
                }
            }
        }
        Ok((l1, mse, count))
    })
    .expect("run");
    println!(
        "one-step over rollouts {from}..{to}: L1 (normalised) {:.5}, velocity MSE {:.3}",
        l1 / count as f64,
        mse / count as f64
    );
}

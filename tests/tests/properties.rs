//! Property tests of the core: determinism (forward and backward), permutation
//! equivariance, blob robustness.

use propnet_core::blob::{CRC, PREFIX_LEN};
use propnet_core::{Engine, Graph, GraphGrad, Model, ModelKind, Workspace};
use propnet_train::blobio::{encode, AlignedBlob};
use propnet_train::scene::Scene;
use propnet_train::synth::{random_weights, small_spec, Rng};
use proptest::prelude::*;

const N: usize = 8;
const R: usize = 24;
const F: usize = 16_384;
type Ws = Workspace<N, R, F>;

const KINDS: [(ModelKind, Scene); 4] = [
    (ModelKind::PropNet, Scene::Rope),
    (ModelKind::VanillaPropNet, Scene::Rope),
    (ModelKind::Interaction, Scene::Cradle),
    (ModelKind::PartialObs, Scene::Box),
];

fn blob_for(kind_idx: usize, steps: u8, seed: u64) -> AlignedBlob {
    let (kind, scene) = KINDS[kind_idx];
    let steps = if kind == ModelKind::Interaction {
        1
    } else {
        steps
    };
    let spec = small_spec(kind, scene, steps).expect("spec");
    encode(&spec, &random_weights(&spec, seed)).expect("encode")
}

/// A random graph: `n` objects, `r` random relations, features in [-3, 3].
fn random_graph(model: &Model<'_>, n: usize, r: usize, seed: u64) -> Graph<N, R> {
    let dims = model.spec().graph_dims();
    let mut rng = Rng::new(seed);
    let mut g = Graph::new(dims).unwrap();
    let mut v = |k: usize| {
        (0..k)
            .map(|_| rng.uniform_f32(-3.0, 3.0))
            .collect::<Vec<f32>>()
    };
    for _ in 0..n {
        let (s, a, ac) = (v(dims.state), v(dims.attr), v(dims.action));
        g.add_object(&s, &a, &ac).unwrap();
    }
    let mut rng = Rng::new(seed ^ 0xABCD);
    for _ in 0..r {
        let (rv, sd) = (rng.below(n), rng.below(n));
        let at: Vec<f32> = (0..dims.rel_attr)
            .map(|_| rng.uniform_f32(0.0, 1.0))
            .collect();
        g.add_relation(rv, sd, &at).unwrap();
    }
    g
}

/// Every output the model gives on `g`, flattened (dynamics: prediction; partial
/// observation: encodings, latent, decodings, and a roll from the latent repeated).
fn outputs(model: &Model<'_>, ws: &mut Ws, g: &Graph<N, R>) -> Vec<f32> {
    let mut e = Engine::new(model.clone(), ws).expect("fits");
    if model.kind() == ModelKind::PartialObs {
        let d = e.decode(g).unwrap();
        let mut v = d.per_object.to_vec();
        v.extend_from_slice(d.latent);
        v.extend_from_slice(d.decoded);
        let lat = d.latent.to_vec();
        let h = model.spec().history as usize;
        let a = model.spec().dims.action as usize;
        let lats: Vec<f32> = (0..h).flat_map(|_| lat.iter().copied()).collect();
        let acts: Vec<f32> = (0..h * a).map(|i| i as f32 * 0.1).collect();
        v.extend_from_slice(e.roll(&lats, &acts).unwrap());
        v
    } else {
        e.predict(g).unwrap().to_vec()
    }
}

/// Every gradient the backward calls give on `g` for a fixed output gradient, flattened
/// (dynamics: `predict_vjp`; partial observation: `encode_vjp` and `roll_vjp`).
fn gradients(model: &Model<'_>, ws: &mut Ws, g: &Graph<N, R>) -> Vec<f32> {
    let mut e = Engine::new(model.clone(), ws).expect("fits");
    let mut grad = Box::new(GraphGrad::<N, R>::new());
    let mut v = Vec::new();
    if model.kind() == ModelKind::PartialObs {
        let z = model.spec().latent_width();
        let dl: Vec<f32> = (0..z).map(|i| (i as f32 * 0.37).sin()).collect();
        e.encode_vjp(g, &dl, &mut grad).unwrap();
        let h = model.spec().history as usize;
        let a = model.spec().dims.action as usize;
        let lats: Vec<f32> = (0..h * z).map(|i| (i as f32 * 0.11).cos()).collect();
        let acts: Vec<f32> = (0..h * a).map(|i| i as f32 * 0.1).collect();
        let (mut gl, mut ga) = (vec![0f32; h * z], vec![0f32; h * a]);
        e.roll_vjp(&lats, &acts, &dl, &mut gl, &mut ga).unwrap();
        v.extend(gl);
        v.extend(ga);
    } else {
        let pos = model.spec().output_width();
        let d: Vec<f32> = (0..g.n_objects() * pos)
            .map(|i| (i as f32 * 0.37).sin())
            .collect();
        e.predict_vjp(g, &d, &mut grad).unwrap();
    }
    for i in 0..g.n_objects() {
        v.extend_from_slice(&grad.state[i]);
        v.extend_from_slice(&grad.action[i]);
        v.extend_from_slice(&grad.attr[i]);
    }
    for k in 0..g.n_relations() {
        v.extend_from_slice(&grad.rel_attr[k]);
    }
    v
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn same_blob_and_graph_give_identical_bits(kind in 0usize..4, steps in 1u8..4, seed: u64, n in 1usize..=N, r in 0usize..=R) {
        let blob = blob_for(kind, steps, seed);
        let model = blob.model().unwrap();
        let g = random_graph(&model, n, r, seed);
        let mut ws1 = Box::new(Ws::new());
        let first = outputs(&model, &mut ws1, &g);
        // Dirty the workspace with another graph, then repeat; then a fresh workspace.
        let other = random_graph(&model, N, R, seed.wrapping_add(1));
        outputs(&model, &mut ws1, &other);
        let again = outputs(&model, &mut ws1, &g);
        let mut ws2 = Box::new(Ws::new());
        let fresh = outputs(&model, &mut ws2, &g);
        prop_assert_eq!(bits(&first), bits(&again));
        prop_assert_eq!(bits(&first), bits(&fresh));
        prop_assert!(first.iter().all(|v| v.is_finite()));
    }

    /// The backward pass is as deterministic as the forward: same bits on repeated calls,
    /// after other graphs dirtied the workspace, and in a fresh workspace.
    #[test]
    fn same_blob_and_graph_give_identical_gradient_bits(kind in 0usize..4, steps in 1u8..4, seed: u64, n in 1usize..=N, r in 0usize..=R) {
        let blob = blob_for(kind, steps, seed);
        let model = blob.model().unwrap();
        let g = random_graph(&model, n, r, seed);
        let mut ws1 = Box::new(Ws::new());
        let first = gradients(&model, &mut ws1, &g);
        let other = random_graph(&model, N, R, seed.wrapping_add(1));
        gradients(&model, &mut ws1, &other);
        outputs(&model, &mut ws1, &other);
        let again = gradients(&model, &mut ws1, &g);
        let mut ws2 = Box::new(Ws::new());
        let fresh = gradients(&model, &mut ws2, &g);
        prop_assert_eq!(bits(&first), bits(&again));
        prop_assert_eq!(bits(&first), bits(&fresh));
        prop_assert!(first.iter().all(|v| v.is_finite()));
    }

    #[test]
    fn relabelling_objects_permutes_outputs(kind in 0usize..4, steps in 1u8..4, seed: u64, n in 2usize..=N, r in 0usize..=R) {
        let blob = blob_for(kind, steps, seed);
        let model = blob.model().unwrap();
        let g = random_graph(&model, n, r, seed);
        // perm[i] = new index of old object i; relations shuffled too.
        let mut rng = Rng::new(seed ^ 77);
        let mut perm: Vec<usize> = (0..n).collect();
        for i in (1..n).rev() { perm.swap(i, rng.below(i + 1)); }
        let mut inv = vec![0; n];
        for (i, &p) in perm.iter().enumerate() { inv[p] = i; }
        let mut rel_order: Vec<usize> = (0..g.n_relations()).collect();
        for i in (1..rel_order.len()).rev() { rel_order.swap(i, rng.below(i + 1)); }
        let mut h: Graph<N, R> = Graph::new(g.dims()).unwrap();
        for &old in &inv {
            h.add_object(g.state(old).unwrap(), g.attr(old).unwrap(), g.action(old).unwrap()).unwrap();
        }
        let mut ga: Graph<N, R> = g.clone();
        ga.clear_relations();
        // Same relation set in the shuffled order, for the original labelling and the new one.
        let attrs: Vec<Vec<f32>> = (0..g.n_relations()).map(|k| rel_attr(&g, k)).collect();
        for &k in &rel_order {
            let (rv, sd) = g.relation(k).unwrap();
            h.add_relation(perm[rv], perm[sd], &attrs[k]).unwrap();
            ga.add_relation(rv, sd, &attrs[k]).unwrap();
        }
        let mut ws = Box::new(Ws::new());
        let a = outputs(&model, &mut ws, &ga);
        let b = outputs(&model, &mut ws, &h);
        prop_assert_eq!(a.len(), b.len());
        let spec = model.spec();
        // Per-object blocks: permute rows; latent and roll are permutation-invariant.
        let blocks: Vec<usize> = if model.kind() == ModelKind::PartialObs {
            vec![spec.latent_width(), 0, spec.dims.state as usize]
        } else {
            vec![spec.output_width()]
        };
        let mut off = 0;
        for w in blocks {
            if w == 0 {
                let z = spec.latent_width();
                for c in 0..z { prop_assert!(close(a[off + c], b[off + c]), "latent {} {} {}", c, a[off + c], b[off + c]); }
                off += z;
                continue;
            }
            for i in 0..n {
                for c in 0..w {
                    let (x, y) = (a[off + i * w + c], b[off + perm[i] * w + c]);
                    prop_assert!(close(x, y), "object {} col {}: {} vs {}", i, c, x, y);
                }
            }
            off += n * w;
        }
        for k in off..a.len() { prop_assert!(close(a[k], b[k]), "roll {}: {} vs {}", k, a[k], b[k]); }
    }

    #[test]
    fn mutated_or_truncated_blobs_never_panic(kind in 0usize..4, seed: u64, cut in any::<prop::sample::Index>(),
                                              muts in prop::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 0..6),
                                              reseal: bool) {
        let blob = blob_for(kind, 2, seed);
        let mut bytes = blob.bytes().to_vec();
        let hl = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
        for (at, v) in &muts {
            // Half the mutations go into the header, where they reach the spec validation.
            let i = if reseal { PREFIX_LEN + at.index(hl - 4) } else { at.index(bytes.len()) };
            bytes[i] ^= v | 1;
        }
        if reseal {
            let crc = CRC.checksum(&bytes[PREFIX_LEN..PREFIX_LEN + hl - 4]);
            bytes[PREFIX_LEN + hl - 4..PREFIX_LEN + hl].copy_from_slice(&crc.to_le_bytes());
        }
        let len = if muts.is_empty() { cut.index(bytes.len()) } else { bytes.len() };
        let b = AlignedBlob::from_bytes(&bytes[..len]);
        let loaded = Model::from_blob(b.bytes());
        if let Ok(model) = loaded {
            // Whatever loads must also run (or refuse) without panicking.
            let mut ws = Box::new(Ws::new());
            if let Ok(mut e) = Engine::new(model.clone(), &mut ws) {
                let d = model.spec().dims;
                if d.state as usize <= 8 && d.attr as usize <= 8 && d.action as usize <= 4 && d.rel_attr as usize <= 4 {
                    let g = random_graph(&model, 3, 4, seed);
                    let _ = e.predict(&g);
                    let _ = e.decode(&g);
                }
            }
        };
    }
}

fn rel_attr<const NN: usize, const RR: usize>(g: &Graph<NN, RR>, k: usize) -> Vec<f32> {
    g.relation_attr(k).unwrap().to_vec()
}

fn close(a: f32, b: f32) -> bool {
    (a - b).abs() <= 1e-4 * (1.0 + a.abs().max(b.abs()))
}

#[test]
fn resealing_an_unmodified_header_keeps_the_blob_valid() {
    let blob = blob_for(0, 2, 1);
    let mut bytes = blob.bytes().to_vec();
    let hl = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
    let crc = CRC.checksum(&bytes[PREFIX_LEN..PREFIX_LEN + hl - 4]);
    bytes[PREFIX_LEN + hl - 4..PREFIX_LEN + hl].copy_from_slice(&crc.to_le_bytes());
    assert_eq!(
        &bytes[..],
        blob.bytes(),
        "the resealing in the mutation test must reproduce postcard's CRC"
    );
}

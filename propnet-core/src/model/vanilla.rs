//! Vanilla PropNet (eq. 3 of the paper) and the Interaction Network (its L = 1 case without
//! effect inputs): per-step relation and object MLPs on the raw object inputs.
//!
//! Step l: `e_k = f_R^l(x_recv, x_send, attr, h_recv, h_send)`, `h_i = f_O^l(x_i, agg_i, h_i)`
//! with `h^0 = 0`; then `out = f_out(h^L)`. The Interaction Network has no `h` inputs and its
//! object MLP gives the output. Relation first layers are factored per object.

use super::propnet::{blocks, widths_sum, GraphIn, REL_BLOCK};
use super::{
    carve, max_out, mlp_tail, relation_input_backward, relation_input_finish, relation_mlp_save,
    relation_tail_scatter, Model,
};
use crate::blob::ModelKind;
use crate::graph::MAX_REL_ATTR;
use crate::nn::{
    fill_rows, gather_add, matmul_acc, matmul_from, matmul_t_acc, mlp_act_floats, mlp_backward,
    mlp_finish_backward, mlp_finish_save, mlp_forward, mlp_forward_save, project, relu_inplace,
    scatter_add, Layers, Linear, Start,
};
use crate::part::{copy, Part};

/// Object-level buffers: `a, b, h, agg, p1, p2, p3, p4`.
const OBJ_BUFS: usize = 8;
/// Relation-level buffers: `ra, rb`, each [`REL_BLOCK`] rows.
const REL_BUFS: usize = 2;

fn n_steps(model: &Model<'_>) -> usize {
    model.spec().steps as usize
}

fn is_in(model: &Model<'_>) -> bool {
    model.kind() == ModelKind::Interaction
}

fn widths(model: &Model<'_>) -> ([usize; OBJ_BUFS], [usize; REL_BUFS]) {
    let nm = model.spec().mlps.len();
    let obj_mlps = [1usize, 3, 5, 7, 9, 11, 13, 15, 17, 19, 21];
    let rel_mlps = [0usize, 2, 4, 6, 8, 10, 12, 14, 16, 18, 20];
    let objs = obj_mlps.part(..(nm / 2).min(obj_mlps.len()));
    let rels = rel_mlps.part(..(nm / 2).min(rel_mlps.len()));
    let mut pp = max_out(model, objs);
    if !is_in(model) {
        pp = pp.max(max_out(model, &[nm - 1]));
    }
    let proj = rels
        .iter()
        .map(|&m| model.mlp(m).first_layer().n_out)
        .max()
        .unwrap_or(0);
    let e = model.mlp(1).last().map_or(0, |l| l.n_out);
    let ee = rels
        .iter()
        .map(|&m| model.mlp(m).last().map_or(0, |l| l.n_out))
        .max()
        .unwrap_or(0);
    let rr = max_out(model, rels);
    ([pp, pp, e, ee, proj, proj, proj, proj], [rr, rr])
}

/// Arena floats on `n` objects, `r` relations.
pub(crate) fn arena_floats(model: &Model<'_>, n: usize, r: usize) -> usize {
    let (o, rl) = widths(model);
    n * o.iter().sum::<usize>() + r.min(REL_BLOCK) * rl.iter().sum::<usize>()
}

/// Multiply-adds of one forward step.
pub(crate) fn multiply_adds(model: &Model<'_>, n: usize, r: usize) -> usize {
    let sum = |x: &[Linear<'_>]| x.iter().map(|l| l.n_in * l.n_out).sum::<usize>();
    let steps = n_steps(model);
    let d = model.spec().object_input();
    let rad = model.spec().dims.rel_attr as usize;
    let e = model.mlp(1).last().map_or(0, |l| l.n_out);
    let mut total = 0;
    for step in 0..steps {
        let rel = model.mlp(2 * step);
        let obj = model.mlp(2 * step + 1);
        let ee = rel.last_layer().n_out;
        total += 2 * n * d * rel.first_layer().n_out + r * rad * rel.first_layer().n_out;
        total += r * (sum(rel) - rel.first_layer().n_in * rel.first_layer().n_out);
        total += n * (d + ee) * obj.first_layer().n_out
            + n * (sum(obj) - obj.first_layer().n_in * obj.first_layer().n_out);
        if step > 0 {
            total += 2 * n * e * rel.first_layer().n_out + n * e * obj.first_layer().n_out;
        }
    }
    if !is_in(model) {
        total += n * sum(model.mlp(2 * steps));
    }
    total
}

/// Layer outputs (rows times output width, every layer) of one forward step.
pub(crate) fn outputs(model: &Model<'_>, n: usize, r: usize) -> usize {
    let steps = n_steps(model);
    let mut total = 0;
    for step in 0..steps {
        total += r * widths_sum(model.mlp(2 * step)) + n * widths_sum(model.mlp(2 * step + 1));
    }
    if !is_in(model) {
        total += n * widths_sum(model.mlp(2 * steps));
    }
    total
}

/// One forward step; writes `out(n, out_width)`.
pub(crate) fn forward(model: &Model<'_>, g: &GraphIn<'_>, arena: &mut [f32], out: &mut [f32]) {
    let (n, r) = (g.n, g.recv.len());
    let (ow, rw) = widths(model);
    let obj_sizes = ow.map(|w| w * n);
    let rel_sizes = rw.map(|w| w * r.min(REL_BLOCK));
    let (obj_arena, rel_arena) =
        arena.split_at_mut(obj_sizes.iter().sum::<usize>().min(arena.len()));
    let (Some([a, b, h, agg, p1, p2, p3, p4]), Some([ra, rb])) =
        (carve(obj_arena, obj_sizes), carve(rel_arena, rel_sizes))
    else {
        debug_assert!(false, "arena checked at bind time");
        return;
    };
    let d = model.spec().object_input();
    let has_h = !is_in(model);
    let e = if has_h {
        model.mlp(1).last().map_or(0, |l| l.n_out)
    } else {
        0
    };
    let steps = n_steps(model);
    h.part_mut(..n * e).fill(0.0); // h^0 = 0                                  (n, e)
    for step in 0..steps {
        let rel = model.mlp(2 * step);
        let obj = model.mlp(2 * step + 1);
        let use_h = has_h && step > 0;

        // e_k = f_R^l(x_recv, x_send, attr, h_recv, h_send), summed into receivers in
        // relation order, in blocks of REL_BLOCK relations.             (n, ee)
        let l0 = rel.first_layer();
        let w1 = l0.n_out;
        let kh = 2 * d + g.rad;
        project(p1, g.x, d, l0.rows(0, d), n, d, w1); // (n, w1)
        project(p2, g.x, d, l0.rows(d, 2 * d), n, d, w1); // (n, w1)
        if use_h {
            project(p3, h, e, l0.rows(kh, kh + e), n, e, w1); // (n, w1)
            project(p4, h, e, l0.rows(kh + e, kh + 2 * e), n, e, w1); // (n, w1)
        }
        let ee = rel.last_layer().n_out;
        agg.part_mut(..n * ee).fill(0.0);
        for (k0, k1) in blocks(r) {
            let mb = k1 - k0;
            let (recv, send) = (g.recv.part(k0..k1), g.send.part(k0..k1));
            fill_rows(ra, l0.b, mb); // (mb, w1)
            gather_add(ra, p1, recv, w1);
            gather_add(ra, p2, send, w1);
            let attrs = g.rel_attr.part(k0 * MAX_REL_ATTR..);
            matmul_acc(ra, attrs, MAX_REL_ATTR, l0.rows(2 * d, kh), mb, g.rad, w1);
            if use_h {
                gather_add(ra, p3, recv, w1);
                gather_add(ra, p4, send, w1);
            }
            relation_tail_scatter(ra, rb, l0, rel.part(1..), mb, recv, agg);
        }

        // h_i = f_O^l(x_i, agg_i, h_i)                             (n, e) or the output
        let o0 = obj.first_layer();
        let wo = o0.n_out;
        matmul_from(a, Start::Bias(o0.b), g.x, d, o0.rows(0, d), n, d, wo);
        matmul_acc(a, agg, ee, o0.rows(d, d + ee), n, ee, wo);
        if use_h {
            matmul_acc(a, h, e, o0.rows(d + ee, d + ee + e), n, e, wo);
        }
        if o0.relu {
            relu_inplace(a.part_mut(..n * wo));
        }
        let res: &[f32] = if mlp_tail(a, b, obj.part(1..), n, false) {
            a
        } else {
            b
        };
        let wl = obj.last_layer().n_out;
        if has_h {
            copy(h.part_mut(..n * wl), res.part(..n * wl));
        } else {
            copy(out.part_mut(..n * wl), res.part(..n * wl));
        }
    }
    if has_h {
        // out = f_out(h^L)                                         (n, out)
        mlp_forward(out, a, b, h, e, model.mlp(2 * steps), n);
    }
}

// ---------------------------------------------------------------------------------------
// Backward pass (gradients with respect to the object inputs and relation attributes).
//
// The forward pass is run again keeping `h^l` and `agg^l` per step; every step's relation
// and object activations are recomputed when its backward runs, relations block by block.
// ---------------------------------------------------------------------------------------

/// Buffers of the backward pass, in carve order.
const GRAD_BUFS: usize = 21;

/// The widest relation effect over the steps.
fn max_effect(model: &Model<'_>) -> usize {
    (0..n_steps(model))
        .map(|s| model.mlp(2 * s).last().map_or(0, |l| l.n_out))
        .max()
        .unwrap_or(0)
}

/// Floats of each backward buffer.
fn grad_sizes(model: &Model<'_>, n: usize, r: usize) -> [usize; GRAD_BUFS] {
    let steps = n_steps(model);
    let sum = |x: &[Linear<'_>]| x.iter().map(|l| l.n_out).sum::<usize>();
    let rels = (0..steps).map(|s| model.mlp(2 * s));
    let objs = (0..steps).map(|s| model.mlp(2 * s + 1));
    let proj = rels
        .clone()
        .map(|x| x.first_layer().n_out)
        .max()
        .unwrap_or(0);
    let ee = max_effect(model);
    let rel_acts = rels.map(sum).max().unwrap_or(0);
    let obj_acts = objs.map(sum).max().unwrap_or(0);
    let all: [usize; 23] = core::array::from_fn(|i| i);
    let maxw = max_out(model, all.part(..model.spec().mlps.len().min(23)));
    let has_h = !is_in(model);
    let e = if has_h {
        model.mlp(1).last().map_or(0, |l| l.n_out)
    } else {
        0
    };
    let pred = if has_h { sum(model.mlp(2 * steps)) } else { 0 };
    let rb = r.min(REL_BLOCK);
    let rows = n.max(rb);
    [
        n * proj,            // pe1
        n * proj,            // pe2
        n * proj,            // pe3
        n * proj,            // pe4
        n * e * (steps + 1), // hs
        n * ee * steps,      // aggs
        n * obj_acts,        // oacts
        n * pred,            // pacts
        n * e,               // dh
        n * e,               // dhp
        n * ee,              // dagg
        n * proj,            // dq1
        n * proj,            // dq2
        n * proj,            // dq3
        n * proj,            // dq4
        n * maxw,            // dpre
        rb * rel_acts,       // racts
        rb * proj,           // dpb
        rb * ee,             // dyb
        rows * maxw,         // ga
        rows * maxw,         // gb
    ]
}

/// Arena floats of [`backward`].
pub(crate) fn grad_floats(model: &Model<'_>, n: usize, r: usize) -> usize {
    grad_sizes(model, n, r).iter().sum()
}

/// Per-object projections of step `step`'s relation first layer: `pe1, pe2` from `x`, and
/// `pe3, pe4` from `h` when `h` is given.
fn projections(
    rel: &[Linear<'_>],
    x: &[f32],
    d: usize,
    rad: usize,
    h: Option<(&[f32], usize)>,
    n: usize,
    pe: [&mut [f32]; 4],
) {
    let l0 = rel.first_layer();
    let w1 = l0.n_out;
    let [pe1, pe2, pe3, pe4] = pe;
    project(pe1, x, d, l0.rows(0, d), n, d, w1);
    project(pe2, x, d, l0.rows(d, 2 * d), n, d, w1);
    if let Some((h, e)) = h {
        let kh = 2 * d + rad;
        project(pe3, h, e, l0.rows(kh, kh + e), n, e, w1);
        project(pe4, h, e, l0.rows(kh + e, kh + 2 * e), n, e, w1);
    }
}

/// One step's object MLP on `[x, agg, h]`, activations kept; returns the offset of its
/// output. Same order of sums as [`forward`].
fn obj_save(
    acts: &mut [f32],
    obj: &[Linear<'_>],
    x: &[f32],
    agg: &[f32],
    h: Option<(&[f32], usize)>,
    (d, ee): (usize, usize),
    n: usize,
) -> usize {
    let o0 = obj.first_layer();
    let wo = o0.n_out;
    matmul_from(acts, Start::Bias(o0.b), x, d, o0.rows(0, d), n, d, wo); // (n, wo)
    matmul_acc(acts, agg, ee, o0.rows(d, d + ee), n, ee, wo);
    if let Some((h, e)) = h {
        matmul_acc(acts, h, e, o0.rows(d + ee, d + ee + e), n, e, wo);
    }
    mlp_finish_save(acts, obj, n, false);
    mlp_act_floats(obj, n) - n * obj.last_layer().n_out
}

/// Backward of [`forward`]: given `dout(n, out_width)`, adds the gradient with respect to
/// the object inputs into `dx(n, d)` and to the relation attributes into `drel` (rows of
/// stride [`MAX_REL_ATTR`]). `arena` holds at least [`grad_floats`] floats.
pub(crate) fn backward(
    model: &Model<'_>,
    g: &GraphIn<'_>,
    arena: &mut [f32],
    dout: &[f32],
    dx: &mut [f32],
    drel: &mut [f32],
) {
    let (n, r) = (g.n, g.recv.len());
    let Some(
        [pe1, pe2, pe3, pe4, hs, aggs, oacts, pacts, dh, dhp, dagg, dq1, dq2, dq3, dq4, dpre, racts, dpb, dyb, ga, gb],
    ) = carve(arena, grad_sizes(model, n, r))
    else {
        debug_assert!(false, "arena checked at bind time");
        return;
    };
    let d = model.spec().object_input();
    let has_h = !is_in(model);
    let e = if has_h {
        model.mlp(1).last().map_or(0, |l| l.n_out)
    } else {
        0
    };
    let steps = n_steps(model);
    let ne = n * e;
    let ee_max = max_effect(model);

    // ---- forward again, keeping h^l and agg^l ----
    hs.part_mut(..ne).fill(0.0); // h^0 = 0                                 (steps + 1, n, e)
    for step in 0..steps {
        let (rel, obj) = (model.mlp(2 * step), model.mlp(2 * step + 1));
        let ee = rel.last_layer().n_out;
        let use_h = has_h && step > 0;
        let (done, next) = hs.split_at_mut_checked((step + 1) * ne).unwrap_or_default();
        let hprev = done.part(step * ne..);
        let h = use_h.then_some((hprev, e));
        projections(
            rel,
            g.x,
            d,
            g.rad,
            h,
            n,
            [&mut *pe1, &mut *pe2, &mut *pe3, &mut *pe4],
        );
        let agg = aggs.part_mut(step * n * ee_max..step * n * ee_max + n * ee); // (n, ee)
        agg.fill(0.0);
        for blk in blocks(r) {
            let mb = blk.1 - blk.0;
            let ph = use_h.then_some((&*pe3, &*pe4));
            let off = relation_mlp_save(racts, rel, (&*pe1, &*pe2), ph, g, d, blk);
            scatter_add(
                agg,
                racts.part(off..off + mb * ee),
                g.recv.part(blk.0..blk.1),
                ee,
            );
        }
        let off = obj_save(oacts, obj, g.x, agg, h, (d, ee), n);
        if has_h {
            copy(next.part_mut(..ne), oacts.part(off..off + ne));
        }
    }

    // ---- backward ----
    if has_h {
        let pred = model.mlp(2 * steps);
        mlp_forward_save(pacts, hs.part(steps * ne..), e, pred, n); // out (n, out)
        dh.part_mut(..ne).fill(0.0); // d h^L                                 (n, e)
        mlp_backward(dh, e, dout, pacts, pred, n, dpre, ga, gb);
    }
    for step in (0..steps).rev() {
        let (rel, obj) = (model.mlp(2 * step), model.mlp(2 * step + 1));
        let ee = rel.last_layer().n_out;
        let (w1, wo) = (rel.first_layer().n_out, obj.first_layer().n_out);
        let use_h = has_h && step > 0;
        let hprev = hs.part(step * ne..(step + 1) * ne);
        let h = use_h.then_some((hprev, e));
        let agg = aggs.part(step * n * ee_max..step * n * ee_max + n * ee);
        obj_save(oacts, obj, g.x, agg, h, (d, ee), n);
        let dy: &[f32] = if has_h { dh } else { dout };
        mlp_finish_backward(dpre, dy, oacts, obj, n, false, ga, gb); // (n, wo)
        let o0 = obj.first_layer();
        matmul_t_acc(dx, d, dpre, o0.rows(0, d), n, d, wo);
        dagg.part_mut(..n * ee).fill(0.0); // (n, ee)
        matmul_t_acc(dagg, ee, dpre, o0.rows(d, d + ee), n, ee, wo);
        dhp.part_mut(..ne).fill(0.0); // d h^l                                 (n, e)
        if use_h {
            matmul_t_acc(dhp, e, dpre, o0.rows(d + ee, d + ee + e), n, e, wo);
        }
        projections(
            rel,
            g.x,
            d,
            g.rad,
            h,
            n,
            [&mut *pe1, &mut *pe2, &mut *pe3, &mut *pe4],
        );
        for q in [&mut *dq1, &mut *dq2, &mut *dq3, &mut *dq4] {
            q.part_mut(..n * w1).fill(0.0);
        }
        let l0 = rel.first_layer();
        for blk in blocks(r) {
            let mb = blk.1 - blk.0;
            let (recv, send) = (g.recv.part(blk.0..blk.1), g.send.part(blk.0..blk.1));
            let ph = use_h.then_some((&*pe3, &*pe4));
            relation_mlp_save(racts, rel, (&*pe1, &*pe2), ph, g, d, blk);
            dyb.part_mut(..mb * ee).fill(0.0); // d e_k = d agg[recv_k]         (mb, ee)
            gather_add(dyb, dagg, recv, ee);
            mlp_finish_backward(dpb, dyb, racts, rel, mb, false, ga, gb); // (mb, w1)
            relation_input_backward(dpb, l0, g, d, blk, (&mut *dq1, &mut *dq2), drel);
            if use_h {
                scatter_add(dq3, dpb, recv, w1);
                scatter_add(dq4, dpb, send, w1);
            }
        }
        relation_input_finish(dx, l0, d, n, (dq1, dq2));
        if use_h {
            let kh = 2 * d + g.rad;
            matmul_t_acc(dhp, e, dq3, l0.rows(kh, kh + e), n, e, w1);
            matmul_t_acc(dhp, e, dq4, l0.rows(kh + e, kh + 2 * e), n, e, w1);
        }
        copy(dh.part_mut(..ne), dhp.part(..ne));
    }
}

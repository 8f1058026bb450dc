//! The PropNet module (eq. 5 of the paper): object and relation encoders, L steps of shared
//! relation/object propagators with residual object effects, and the predictor.
//!
//! The relation layers' inputs are concatenations `[x_receiver, x_sender, attr]` and
//! `[c_r, h_receiver, h_sender]`; their first layers are computed as per-object
//! projections gathered to relations (`W·[a; b] = W_a·a + W_b·b`), and `W_c·c_r + b` once
//! per call, since `c_r` is the same at every step.

use super::{
    carve, max_out, mlp_tail, relation_input_backward, relation_input_finish, relation_mlp_save,
    relation_tail_scatter, Model,
};
use crate::graph::MAX_REL_ATTR;
use crate::nn::{
    fill_rows, gather_add, linear_forward, matmul_acc, matmul_from, matmul_t_acc, mlp_act_floats,
    mlp_backward, mlp_finish_backward, mlp_finish_save, mlp_forward, mlp_forward_save, project,
    relation_pass, relu_backward, relu_inplace, residual_act, scatter_add, Layers, Linear, Start,
};
use crate::part::{copy, Part};

/// Number of object-level buffers: `a, b, c_o, h, agg, p1, p2, oc`.
const OBJ_BUFS: usize = 8;
/// Number of relation-level buffers: `ra, rb, crel`.
const REL_BUFS: usize = 3;

/// Relations per block: relation MLPs run on this many rows at a time, so their scratch
/// stays in cache and the workspace does not grow with relations times hidden width.
/// Rows are independent, so blocking never changes a result bit.
pub(crate) const REL_BLOCK: usize = 32;

/// `(start, end)` of each block of at most [`REL_BLOCK`] of `r` relations.
pub(crate) fn blocks(r: usize) -> impl Iterator<Item = (usize, usize)> {
    (0..r.div_ceil(REL_BLOCK)).map(move |b| (b * REL_BLOCK, ((b + 1) * REL_BLOCK).min(r)))
}

/// The five MLPs of the module starting at MLP `m`.
fn mlps<'m, 'a>(model: &'m Model<'a>, m: usize) -> [&'m [Linear<'a>]; 5] {
    core::array::from_fn(|i| model.mlp(m + i))
}

/// Row widths of the module's buffers: `(object-level, relation-level)`.
fn widths(model: &Model<'_>, m: usize) -> ([usize; OBJ_BUFS], [usize; REL_BUFS]) {
    let [oe, re, rp, op, _] = mlps(model, m);
    let last = |x: &[Linear<'_>]| x.last_layer().n_out;
    let pp = max_out(model, &[m, m + 3, m + 4]);
    let proj = re.first_layer().n_out.max(rp.first_layer().n_out);
    let e = last(op);
    let obj = [
        pp,
        pp,
        last(oe),
        e,
        last(rp),
        proj,
        proj,
        op.first_layer().n_out,
    ];
    let rr = max_out(model, &[m + 1, m + 2]);
    (obj, [rr, rr, rp.first_layer().n_out])
}

/// Relation-level buffers in floats: the two scratch blocks hold [`REL_BLOCK`] rows, the
/// step-invariant `crel` all `r`.
fn rel_sizes(rw: [usize; REL_BUFS], r: usize) -> [usize; REL_BUFS] {
    let rb = r.min(REL_BLOCK);
    [rw[0] * rb, rw[1] * rb, rw[2] * r]
}

/// Arena floats for the module at MLP `m` on `n` objects, `r` relations.
pub(crate) fn arena_floats(model: &Model<'_>, m: usize, n: usize, r: usize) -> usize {
    let (o, rl) = widths(model, m);
    n * o.iter().sum::<usize>() + rel_sizes(rl, r).iter().sum::<usize>()
}

/// Multiply-adds of one call of the module.
pub(crate) fn multiply_adds(
    model: &Model<'_>,
    m: usize,
    steps: usize,
    n: usize,
    r: usize,
) -> usize {
    let [oe, re, rp, op, pr] = mlps(model, m);
    let sum = |x: &[Linear<'_>]| x.iter().map(|l| l.n_in * l.n_out).sum::<usize>();
    let d = oe.first_layer().n_in;
    let rad = re.first_layer().n_in - 2 * d;
    let wcr = re.last_layer().n_out;
    let wco = oe.last_layer().n_out;
    let e = op.last_layer().n_out;
    let ee = rp.last_layer().n_out;
    let mut total =
        n * sum(oe) + 2 * n * d * re.first_layer().n_out + r * rad * re.first_layer().n_out;
    total += r * (sum(re) - re.first_layer().n_in * re.first_layer().n_out);
    total += r * wcr * rp.first_layer().n_out + n * wco * op.first_layer().n_out;
    let rp_tail = sum(rp) - rp.first_layer().n_in * rp.first_layer().n_out;
    let op_tail = sum(op) - op.first_layer().n_in * op.first_layer().n_out;
    for step in 0..steps {
        if step > 0 {
            total += 2 * n * e * rp.first_layer().n_out;
        }
        total += r * rp_tail + n * ee * op.first_layer().n_out + n * op_tail;
    }
    total + n * sum(pr)
}

/// Layer outputs (rows times output width, every layer) of one call of the module: the
/// per-output work (bias, activation, store) beside the multiply-adds.
pub(crate) fn outputs(model: &Model<'_>, m: usize, steps: usize, n: usize, r: usize) -> usize {
    let [oe, re, rp, op, pr] = mlps(model, m);
    n * (widths_sum(oe) + widths_sum(pr))
        + r * widths_sum(re)
        + steps * (r * widths_sum(rp) + n * widths_sum(op))
}

/// The output widths of an MLP's layers, summed.
pub(crate) fn widths_sum(mlp: &[Linear<'_>]) -> usize {
    mlp.iter().map(|l| l.n_out).sum()
}

/// Graph inputs of one module call.
pub(crate) struct GraphIn<'g> {
    /// Objects.
    pub n: usize,
    /// Object inputs `(n, d)`, packed.
    pub x: &'g [f32],
    /// Relation attributes, rows of stride [`MAX_REL_ATTR`].
    pub rel_attr: &'g [f32],
    /// Width of the relation attributes.
    pub rad: usize,
    /// Receiver of each relation.
    pub recv: &'g [u16],
    /// Sender of each relation.
    pub send: &'g [u16],
}

/// Runs the module at MLP `m` for `steps` propagation steps; writes `out(n, out_width)`.
/// `arena` holds at least [`arena_floats`] floats (checked by the engine).
pub(crate) fn forward(
    model: &Model<'_>,
    m: usize,
    steps: usize,
    g: &GraphIn<'_>,
    arena: &mut [f32],
    out: &mut [f32],
) {
    let n = g.n;
    let r = g.recv.len();
    let (ow, rw) = widths(model, m);
    let obj_sizes = ow.map(|w| w * n);
    let rel_sizes = rel_sizes(rw, r);
    let (obj_arena, rel_arena) =
        arena.split_at_mut(obj_sizes.iter().sum::<usize>().min(arena.len()));
    let (Some([a, b, c_o, h, agg, p1, p2, oc]), Some([ra, rb, crel])) =
        (carve(obj_arena, obj_sizes), carve(rel_arena, rel_sizes))
    else {
        debug_assert!(false, "arena checked at bind time");
        return;
    };
    let [oe, re, rp, op, pr] = mlps(model, m);
    let d = oe.first_layer().n_in;

    // c_o = f_O^enc(x)                                             (n, wco)
    mlp_forward(c_o, a, b, g.x, d, oe, n);
    let wco = oe.last_layer().n_out;

    // c_r = f_R^enc([x_recv, x_send, attr]), then crel = W_c · c_r + b, the step-invariant
    // part of the relation propagator, in blocks of REL_BLOCK relations.     (r, wr)
    let l0 = re.first_layer();
    let w1 = l0.n_out;
    project(p1, g.x, d, l0.rows(0, d), n, d, w1); // (n, w1)
    project(p2, g.x, d, l0.rows(d, 2 * d), n, d, w1); // (n, w1)
    let wcr = re.last_layer().n_out;
    let rp0 = rp.first_layer();
    let wr = rp0.n_out;
    for (k0, k1) in blocks(r) {
        let mb = k1 - k0;
        let (recv, send) = (g.recv.part(k0..k1), g.send.part(k0..k1));
        fill_rows(ra, l0.b, mb); // (mb, w1)
        gather_add(ra, p1, recv, w1);
        gather_add(ra, p2, send, w1);
        let attrs = g.rel_attr.part(k0 * MAX_REL_ATTR..);
        matmul_acc(
            ra,
            attrs,
            MAX_REL_ATTR,
            l0.rows(2 * d, 2 * d + g.rad),
            mb,
            g.rad,
            w1,
        );
        if l0.relu {
            relu_inplace(ra.part_mut(..mb * w1));
        }
        let cr: &[f32] = if mlp_tail(ra, rb, re.part(1..), mb, false) {
            ra
        } else {
            rb
        }; // (mb, wcr)
        let cb = crel.part_mut(k0 * wr..k1 * wr);
        matmul_from(
            cb,
            Start::Bias(rp0.b),
            cr,
            wcr,
            rp0.rows(0, wcr),
            mb,
            wcr,
            wr,
        );
    }

    // oc = W_c · c_o + b  (the step-invariant part of the object propagator)       (n, wo)
    let op0 = op.first_layer();
    let wo = op0.n_out;
    matmul_from(
        oc,
        Start::Bias(op0.b),
        c_o,
        wco,
        op0.rows(0, wco),
        n,
        wco,
        wo,
    );

    let e = op.last_layer().n_out;
    let ee = rp.last_layer().n_out;
    let op_last_relu = op.last_layer().relu;
    h.part_mut(..n * e).fill(0.0); // h^0 = 0                                   (n, e)
    for step in 0..steps {
        // e_k = f_R(c_r, h_recv, h_send), summed into its receiver:
        // agg_i = sum of e_k over relations received by i, in relation order.   (n, ee)
        if step > 0 {
            project(p1, h, e, rp0.rows(wcr, wcr + e), n, e, wr); // (n, wr)
            project(p2, h, e, rp0.rows(wcr + e, wcr + 2 * e), n, e, wr); // (n, wr)
        }
        agg.part_mut(..n * ee).fill(0.0);
        if rp.len() == 1 {
            // A one-layer propagator: every relation in one pass, no scratch.
            let q = (step > 0).then_some((&*p1, &*p2));
            relation_pass(agg, crel.part(..r * wr), q, g.recv, g.send, wr, rp0.relu);
        }
        for (k0, k1) in blocks(r).filter(|_| rp.len() > 1) {
            let mb = k1 - k0;
            let (recv, send) = (g.recv.part(k0..k1), g.send.part(k0..k1));
            copy(ra.part_mut(..mb * wr), crel.part(k0 * wr..k1 * wr)); // (mb, wr)
            if step > 0 {
                gather_add(ra, p1, recv, wr);
                gather_add(ra, p2, send, wr);
            }
            relation_tail_scatter(ra, rb, rp0, rp.part(1..), mb, recv, agg);
        }
        // h = act(f_O(c_o, agg) + h)                            (n, e)
        let oc = Start::Rows(oc.part(..n * wo));
        matmul_from(a, oc, agg, ee, op0.rows(wco, wco + ee), n, ee, wo);
        let yv: &[f32] = if op.len() == 1 {
            a
        } else {
            if op0.relu {
                relu_inplace(a.part_mut(..n * wo));
            }
            if mlp_tail(a, b, op.part(1..), n, true) {
                a
            } else {
                b
            }
        };
        residual_act(h.part_mut(..n * e), yv.part(..n * e), op_last_relu);
    }
    // out = f_O^out(h)                                             (n, out)
    if pr.len() == 1 {
        linear_forward(out, h, e, pr.first_layer(), n);
    } else {
        mlp_forward(out, a, b, h, e, pr, n);
    }
}

// ---------------------------------------------------------------------------------------
// Backward pass (gradients with respect to the object inputs and relation attributes).
//
// The forward pass is run again, keeping only object-level values per step (`h^l`,
// `agg^l`) and the step-invariant `crel`; relation activations are recomputed block by
// block when the backward pass needs them, so memory grows with relations times one
// width, never times layers or steps.
// ---------------------------------------------------------------------------------------

/// Buffers of the backward pass, in carve order.
const GRAD_BUFS: usize = 24;

/// Floats of each backward buffer for the module at MLP `m`.
fn grad_sizes(model: &Model<'_>, m: usize, steps: usize, n: usize, r: usize) -> [usize; GRAD_BUFS] {
    let [oe, re, rp, op, pr] = mlps(model, m);
    let last = |x: &[Linear<'_>]| x.last_layer().n_out;
    let sum = |x: &[Linear<'_>]| x.iter().map(|l| l.n_out).sum::<usize>();
    let (wco, wcr, e, ee) = (last(oe), last(re), last(op), last(rp));
    let (w1, wr, wo) = (
        re.first_layer().n_out,
        rp.first_layer().n_out,
        op.first_layer().n_out,
    );
    let proj = w1.max(wr);
    let maxw = max_out(model, &[m, m + 1, m + 2, m + 3, m + 4]);
    let rb = r.min(REL_BLOCK);
    let rows = n.max(rb);
    [
        n * sum(oe),               // co_acts
        n * w1,                    // pe1
        n * w1,                    // pe2
        n * wr,                    // q1
        n * wr,                    // q2
        n * wo,                    // oc
        n * e * (steps + 1),       // hs
        n * ee * steps,            // aggs
        n * sum(op),               // oacts
        n * sum(pr),               // pacts
        n * e,                     // dh
        n * wo,                    // doc
        n * ee,                    // dagg
        n * proj,                  // dq1
        n * proj,                  // dq2
        n * wco,                   // dco
        n * maxw,                  // dpre
        r * wr,                    // crel
        r * wr,                    // dcrel
        rb * sum(re).max(sum(rp)), // racts
        rb * proj,                 // dpb
        rb * ee.max(wcr),          // dyb
        rows * maxw,               // ga
        rows * maxw,               // gb
    ]
}

/// Arena floats of [`backward`] for the module at MLP `m`.
pub(crate) fn grad_floats(model: &Model<'_>, m: usize, steps: usize, n: usize, r: usize) -> usize {
    grad_sizes(model, m, steps, n, r).iter().sum()
}

/// The relation propagator on relations `k0..k1`: `crel + q1[recv] + q2[send]` (the last two
/// only after the first step), every activation kept; returns the offset of the effects
/// `(mb, ee)`. Same order of sums as [`forward`].
fn rel_prop_save(
    acts: &mut [f32],
    rp: &[Linear<'_>],
    crel: &[f32],
    q: Option<(&[f32], &[f32])>,
    g: &GraphIn<'_>,
    (k0, k1): (usize, usize),
) -> usize {
    let mb = k1 - k0;
    let wr = rp.first_layer().n_out;
    copy(acts.part_mut(..mb * wr), crel.part(k0 * wr..k1 * wr)); // (mb, wr)
    if let Some((q1, q2)) = q {
        gather_add(acts, q1, g.recv.part(k0..k1), wr);
        gather_add(acts, q2, g.send.part(k0..k1), wr);
    }
    mlp_finish_save(acts, rp, mb, false);
    mlp_act_floats(rp, mb) - mb * rp.last_layer().n_out
}

/// The object propagator `oc + agg · W_agg` then its layers, the last activation left for
/// the residual; every activation kept; returns the offset of `y` `(n, e)`.
fn obj_prop_save(
    acts: &mut [f32],
    op: &[Linear<'_>],
    oc: &[f32],
    agg: &[f32],
    (wco, ee): (usize, usize),
    n: usize,
) -> usize {
    let op0 = op.first_layer();
    let wo = op0.n_out;
    let oc = Start::Rows(oc.part(..n * wo));
    matmul_from(acts, oc, agg, ee, op0.rows(wco, wco + ee), n, ee, wo); // (n, wo)
    mlp_finish_save(acts, op, n, true);
    mlp_act_floats(op, n) - n * op.last_layer().n_out
}

/// Backward of [`forward`]: given `dout(n, out_width)`, the gradient of a scalar loss with
/// respect to the module's output, adds its gradient with respect to the object inputs
/// into `dx(n, d)` and with respect to the relation attributes into `drel` (rows of stride
/// [`MAX_REL_ATTR`]). `arena` holds at least [`grad_floats`] floats (checked by the engine).
#[allow(clippy::too_many_arguments)]
pub(crate) fn backward(
    model: &Model<'_>,
    m: usize,
    steps: usize,
    g: &GraphIn<'_>,
    arena: &mut [f32],
    dout: &[f32],
    dx: &mut [f32],
    drel: &mut [f32],
) {
    let n = g.n;
    let r = g.recv.len();
    let Some(
        [co_acts, pe1, pe2, q1, q2, oc, hs, aggs, oacts, pacts, dh, doc, dagg, dq1, dq2, dco, dpre, crel, dcrel, racts, dpb, dyb, ga, gb],
    ) = carve(arena, grad_sizes(model, m, steps, n, r))
    else {
        debug_assert!(false, "arena checked at bind time");
        return;
    };
    let [oe, re, rp, op, pr] = mlps(model, m);
    let last = |x: &[Linear<'_>]| x.last_layer().n_out;
    let d = oe.first_layer().n_in;
    let (wco, wcr, e, ee) = (last(oe), last(re), last(op), last(rp));
    let (l0, rp0, op0) = (re.first_layer(), rp.first_layer(), op.first_layer());
    let (w1, wr, wo) = (l0.n_out, rp0.n_out, op0.n_out);
    let op_last_relu = op.last_layer().relu;
    let ne = n * e;

    // ---- forward again, keeping h^l, agg^l and crel ----
    mlp_forward_save(co_acts, g.x, d, oe, n); // c_o = last (n, wco)
    let co = mlp_act_floats(oe, n) - n * wco;
    project(pe1, g.x, d, l0.rows(0, d), n, d, w1); // (n, w1)
    project(pe2, g.x, d, l0.rows(d, 2 * d), n, d, w1); // (n, w1)
    for blk in blocks(r) {
        let mb = blk.1 - blk.0;
        let off = relation_mlp_save(racts, re, (pe1, pe2), None, g, d, blk); // c_r (mb, wcr)
        let cb = crel.part_mut(blk.0 * wr..blk.1 * wr); // (mb, wr)
        let cr = racts.part(off..);
        matmul_from(
            cb,
            Start::Bias(rp0.b),
            cr,
            wcr,
            rp0.rows(0, wcr),
            mb,
            wcr,
            wr,
        );
    }
    let c_o = co_acts.part(co..);
    matmul_from(
        oc,
        Start::Bias(op0.b),
        c_o,
        wco,
        op0.rows(0, wco),
        n,
        wco,
        wo,
    ); // (n, wo)
    hs.part_mut(..ne).fill(0.0); // h^0 = 0                                 (steps + 1, n, e)
    for step in 0..steps {
        let (done, next) = hs.split_at_mut_checked((step + 1) * ne).unwrap_or_default();
        let hprev = done.part(step * ne..);
        if step > 0 {
            project(q1, hprev, e, rp0.rows(wcr, wcr + e), n, e, wr); // (n, wr)
            project(q2, hprev, e, rp0.rows(wcr + e, wcr + 2 * e), n, e, wr); // (n, wr)
        }
        let agg = aggs.part_mut(step * n * ee..(step + 1) * n * ee); // (n, ee)
        agg.fill(0.0);
        for blk in blocks(r) {
            let mb = blk.1 - blk.0;
            let q = (step > 0).then_some((&*q1, &*q2));
            let off = rel_prop_save(racts, rp, crel, q, g, blk);
            scatter_add(
                agg,
                racts.part(off..off + mb * ee),
                g.recv.part(blk.0..blk.1),
                ee,
            );
        }
        let yo = obj_prop_save(oacts, op, oc, agg, (wco, ee), n);
        for ((hn, hp), y) in next
            .part_mut(..ne)
            .iter_mut()
            .zip(hprev)
            .zip(oacts.part(yo..))
        {
            *hn = *hp + *y;
        }
        if op_last_relu {
            relu_inplace(next.part_mut(..ne));
        }
    }
    mlp_forward_save(pacts, hs.part(steps * ne..), e, pr, n); // out (n, out)

    // ---- backward ----
    dh.part_mut(..ne).fill(0.0); // d h^L                                     (n, e)
    mlp_backward(dh, e, dout, pacts, pr, n, dpre, ga, gb);
    doc.part_mut(..n * wo).fill(0.0);
    dcrel.part_mut(..r * wr).fill(0.0);
    for step in (0..steps).rev() {
        let hprev = hs.part(step * ne..(step + 1) * ne);
        let hnext = hs.part((step + 1) * ne..(step + 2) * ne);
        // h^{l+1} = act(h^l + y): dh becomes d(h^l + y), which is also d h^l's residual part.
        if op_last_relu {
            relu_backward(dh.part_mut(..ne), hnext);
        }
        let agg = aggs.part(step * n * ee..(step + 1) * n * ee);
        obj_prop_save(oacts, op, oc, agg, (wco, ee), n);
        mlp_finish_backward(dpre, dh, oacts, op, n, true, ga, gb); // (n, wo)
        for (a, b) in doc.part_mut(..n * wo).iter_mut().zip(dpre.part(..n * wo)) {
            *a += *b;
        }
        dagg.part_mut(..n * ee).fill(0.0); // (n, ee)
        matmul_t_acc(dagg, ee, dpre, op0.rows(wco, wco + ee), n, ee, wo);
        let with_h = step > 0;
        if with_h {
            project(q1, hprev, e, rp0.rows(wcr, wcr + e), n, e, wr);
            project(q2, hprev, e, rp0.rows(wcr + e, wcr + 2 * e), n, e, wr);
            dq1.part_mut(..n * wr).fill(0.0);
            dq2.part_mut(..n * wr).fill(0.0);
        }
        for blk in blocks(r) {
            let mb = blk.1 - blk.0;
            let (recv, send) = (g.recv.part(blk.0..blk.1), g.send.part(blk.0..blk.1));
            let q = with_h.then_some((&*q1, &*q2));
            rel_prop_save(racts, rp, crel, q, g, blk);
            dyb.part_mut(..mb * ee).fill(0.0); // d e_k = d agg[recv_k]         (mb, ee)
            gather_add(dyb, dagg, recv, ee);
            mlp_finish_backward(dpb, dyb, racts, rp, mb, false, ga, gb); // (mb, wr)
            for (a, b) in dcrel
                .part_mut(blk.0 * wr..blk.1 * wr)
                .iter_mut()
                .zip(dpb.part(..mb * wr))
            {
                *a += *b;
            }
            if with_h {
                scatter_add(dq1, dpb, recv, wr);
                scatter_add(dq2, dpb, send, wr);
            }
        }
        if with_h {
            // d h^l = d(h^l + y) + dq1 · W_h1^T + dq2 · W_h2^T          (n, e)
            matmul_t_acc(dh, e, dq1, rp0.rows(wcr, wcr + e), n, e, wr);
            matmul_t_acc(dh, e, dq2, rp0.rows(wcr + e, wcr + 2 * e), n, e, wr);
        }
    }
    // c_o: d c_o = d oc · W_c^T, then through the object encoder   (n, wco)
    dco.part_mut(..n * wco).fill(0.0);
    matmul_t_acc(dco, wco, doc, op0.rows(0, wco), n, wco, wo);
    mlp_backward(dx, d, dco, co_acts, oe, n, dpre, ga, gb);
    // c_r: d c_r = d crel · W_c^T, then through the relation encoder, block by block.
    dq1.part_mut(..n * w1).fill(0.0);
    dq2.part_mut(..n * w1).fill(0.0);
    for blk in blocks(r) {
        let mb = blk.1 - blk.0;
        relation_mlp_save(racts, re, (pe1, pe2), None, g, d, blk);
        dyb.part_mut(..mb * wcr).fill(0.0); // (mb, wcr)
        matmul_t_acc(
            dyb,
            wcr,
            dcrel.part(blk.0 * wr..),
            rp0.rows(0, wcr),
            mb,
            wcr,
            wr,
        );
        mlp_finish_backward(dpb, dyb, racts, re, mb, false, ga, gb); // (mb, w1)
        relation_input_backward(dpb, l0, g, d, blk, (&mut *dq1, &mut *dq2), drel);
    }
    relation_input_finish(dx, l0, d, n, (dq1, dq2));
}

//! `Linear` layers read in place from the blob, their forward kernels and MLP chaining.
//!
//! No kernel panics: each checks the lengths of what it is given once, on entry (a call
//! that does not fit does nothing, or as much as fits; the engine's sizes make every call
//! fit), and its loops then run on lengths the compiler sees, without bounds checks.

use crate::part::{copy, Part};
use multiversion::multiversion;
use multiversion::target::target_cfg_f;

/// A dense layer `y = x · W + b` (then ReLU if `relu`), read in place from the blob.
#[derive(Debug, Clone, Copy)]
pub struct Linear<'a> {
    /// Weights, `(n_in, n_out)` row-major: row `k` holds the weights of input `k`.
    pub w: &'a [f32],
    /// Bias, `(n_out)`.
    pub b: &'a [f32],
    /// Input width.
    pub n_in: usize,
    /// Output width.
    pub n_out: usize,
    /// Whether a ReLU follows.
    pub relu: bool,
}

impl<'a> Linear<'a> {
    /// The weight rows of inputs `k0..k1`, `(k1 - k0, n_out)`: the block that multiplies one
    /// segment of a concatenated input.
    #[inline]
    pub fn rows(&self, k0: usize, k1: usize) -> &'a [f32] {
        self.w.part(k0 * self.n_out..k1 * self.n_out)
    }
}

/// The layer an empty MLP's missing first or last layer reads as: no widths, no weights.
static NO_LAYER: Linear<'static> = Linear {
    w: &[],
    b: &[],
    n_in: 0,
    n_out: 0,
    relu: false,
};

/// The first and last layers of an MLP. The spec check at load makes every MLP of a model
/// non-empty; an empty one reads as a layer of no widths (never a panic).
pub trait Layers<'a> {
    /// The first layer.
    fn first_layer(&self) -> &Linear<'a>;
    /// The last layer.
    fn last_layer(&self) -> &Linear<'a>;
}

impl<'a> Layers<'a> for [Linear<'a>] {
    #[inline(always)]
    fn first_layer(&self) -> &Linear<'a> {
        self.first().unwrap_or(&NO_LAYER)
    }
    #[inline(always)]
    fn last_layer(&self) -> &Linear<'a> {
        self.last().unwrap_or(&NO_LAYER)
    }
}

/// Columns per register tile for the target a kernel is compiled for: 48 with AVX-512
/// (three vectors a row; [`matmul_acc`] tiles 3 rows) and 16 with AVX2 (two vectors a row;
/// 6 rows, then 4), without AVX 4 x 8 fill 8 of the 16 SSE registers (4 x 16 would spill); on Arm
/// (Cortex-M4F, 32 single-precision registers, no SIMD) 4 x 4 scalar accumulators. The tile
/// shape never changes the order of any sum, so results are the same bits on every target.
const fn tile_cols(avx512: bool, avx2: bool) -> usize {
    if cfg!(target_arch = "arm") {
        4
    } else if avx512 {
        48
    } else if avx2 {
        16
    } else {
        8
    }
}
/// Rows per register tile (after the 6-row tiles of AVX2 and AVX-512).
const TR: usize = 4;

/// Where the accumulators of a product start.
#[derive(Debug, Clone, Copy)]
pub enum Start<'a> {
    /// At the output's values: `out += x · w`.
    Out,
    /// At zero: `out = x · w` (the bits of zeroing `out`, then [`Start::Out`]).
    Zero,
    /// At a bias row `(no)`, the same for every row: `out = b + x · w` (the bits of
    /// [`fill_rows`], then [`Start::Out`]).
    Bias(&'a [f32]),
    /// At the rows of another buffer `(n, no)`, packed: `out = src + x · w` (the bits of
    /// copying `src` to `out`, then [`Start::Out`]).
    Rows(&'a [f32]),
}

impl<'a> Start<'a> {
    /// This start for the block of output floats `floats`: a [`Start::Rows`] source is cut
    /// to the same floats.
    #[inline(always)]
    fn at(self, floats: core::ops::Range<usize>) -> Self {
        match self {
            Start::Rows(src) => Start::Rows(src.part(floats)),
            s => s,
        }
    }
}

/// `out(n, no) += x(n, ni) · w(ni, no)`; rows of `x` are `xs` apart, rows of `out` packed.
///
/// Each `out[r][j]` accumulates `x[r][k] * w[k][j]` for `k = 0..ni` in order. With the
/// `std` feature on x86-64 the CPU's widest vectors are chosen at run time (AVX-512, AVX2,
/// else SSE2: see the crate's "Kernels" section); every choice gives the same bits.
#[inline]
pub fn matmul_acc(
    out: &mut [f32],
    x: &[f32],
    xs: usize,
    w: &[f32],
    n: usize,
    ni: usize,
    no: usize,
) {
    matmul_from(out, Start::Out, x, xs, w, n, ni, no);
}

/// `out(n, no) = start + x(n, ni) · w(ni, no)`: [`matmul_acc`] with its accumulators
/// started in registers at `start`, so that a bias or a zero start costs no pass over `out`.
#[multiversion(targets("x86_64+avx512f+avx2+fma", "x86_64+avx2+fma"))]
#[allow(clippy::too_many_arguments)]
pub fn matmul_from(
    out: &mut [f32],
    start: Start<'_>,
    x: &[f32],
    xs: usize,
    w: &[f32],
    n: usize,
    ni: usize,
    no: usize,
) {
    const TC: usize = tile_cols(
        target_cfg_f!(target_feature = "avx512f"),
        target_cfg_f!(target_feature = "avx2"),
    );
    matmul_acc_tiled::<TC>(out, start, x, xs, w, n, ni, no);
}

/// [`matmul_acc`] with register tiles of [`TR`] rows by `TC` columns, compiled with the
/// target features of its caller.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub(crate) fn matmul_acc_tiled<const TC: usize>(
    out: &mut [f32],
    start: Start<'_>,
    x: &[f32],
    xs: usize,
    w: &[f32],
    n: usize,
    ni: usize,
    no: usize,
) {
    debug_assert!(out.len() >= n * no);
    debug_assert!(w.len() >= ni * no);
    debug_assert!(n == 0 || x.len() >= (n - 1) * xs + ni);
    if no == 0 {
        return;
    }
    if ni == 0 {
        // No products: the output is its start.
        match start {
            Start::Out => {}
            Start::Zero => out.part_mut(..n * no).fill(0.0),
            Start::Bias(b) => fill_rows(out, b, n),
            Start::Rows(src) => copy(out.part_mut(..n * no), src.part(..n * no)),
        }
        return;
    }
    let Some(w) = w.get(..ni * no) else {
        return;
    };
    let row = |r: usize| x.part(r * xs..r * xs + ni);
    let mut r = 0;
    // With AVX-512 (`TC == 48`), 3-row tiles: 9 vector accumulators of the 32 registers.
    // Where AVX-512's masked and gathered accesses are available, LLVM vectorizes a tile of
    // 4 or 6 rows across its rows instead of along its columns (one vector a column, the
    // accumulators spilled, gathered and scattered: tens of times slower); a tile of 3
    // rows it vectorizes along the columns. The 1 or 2 rows left go as single rows.
    while TC == 48 && r + 3 <= n {
        let [x0, x1, x2]: [&[f32]; 3] = core::array::from_fn(|rr| row(r + rr));
        let cols = x0.iter().zip(x1).zip(x2).map(|((a, b), c)| [*a, *b, *c]);
        let rows = r * no..(r + 3) * no;
        tile_rows::<3, TC, _>(out.part_mut(rows.clone()), start.at(rows), cols, w, ni, no);
        r += 3;
    }
    // With AVX2 (`TC == 16`), 6-row tiles first: 12 vector accumulators, 2 weight vectors
    // and a broadcast fill 15 of the 16 AVX registers, and each weight load and loop step
    // serves 6 rows instead of 4. One fewer where that leaves 4-row tiles instead of 2 or 3
    // single rows (a 32-relation block: 4 x 6 + 2 x 4, not 5 x 6 + 2 x 1).
    let six = if TC == 16 && n >= 6 && matches!(n % 6, 2 | 3) {
        6 * (n / 6 - 1)
    } else {
        n
    };
    while TC == 16 && r + 6 <= six {
        let [x0, x1, x2, x3, x4, x5]: [&[f32]; 6] = core::array::from_fn(|rr| row(r + rr));
        let cols = x0.iter().zip(x1).zip(x2).zip(x3).zip(x4).zip(x5);
        let cols = cols.map(|(((((a, b), c), d), e), f)| [*a, *b, *c, *d, *e, *f]);
        let rows = r * no..(r + 6) * no;
        tile_rows::<6, TC, _>(out.part_mut(rows.clone()), start.at(rows), cols, w, ni, no);
        r += 6;
    }
    // 4-row tiles; on Arm (32 FPU registers, a 6 x 4 tile spills) a 2-row tile before the
    // single rows.
    while r + TR <= n {
        let [x0, x1, x2, x3]: [&[f32]; TR] = core::array::from_fn(|rr| row(r + rr));
        let cols = x0.iter().zip(x1).zip(x2).zip(x3);
        let cols = cols.map(|(((a, b), c), d)| [*a, *b, *c, *d]);
        let rows = r * no..(r + TR) * no;
        tile_rows::<TR, TC, _>(out.part_mut(rows.clone()), start.at(rows), cols, w, ni, no);
        r += TR;
    }
    #[cfg(target_arch = "arm")]
    while r + 2 <= n {
        let cols = row(r).iter().zip(row(r + 1)).map(|(a, b)| [*a, *b]);
        let rows = r * no..(r + 2) * no;
        tile_rows::<2, TC, _>(out.part_mut(rows.clone()), start.at(rows), cols, w, ni, no);
        r += 2;
    }
    while r < n {
        let cols = row(r).iter().map(|a| [*a]);
        let rows = r * no..(r + 1) * no;
        tile_rows::<1, TC, _>(out.part_mut(rows.clone()), start.at(rows), cols, w, ni, no);
        r += 1;
    }
}

/// Rows of `out` (`RR` of them, packed) += the rows of `x` given as `cols`, its columns
/// (`cols` yields `x[..][k]` for `k = 0..ni`), times `w`, in tiles of `TC` columns.
#[inline(always)]
fn tile_rows<const RR: usize, const TC: usize, I: Iterator<Item = [f32; RR]> + Clone>(
    out: &mut [f32],
    start: Start<'_>,
    cols: I,
    w: &[f32],
    ni: usize,
    no: usize,
) {
    if out.len() != RR * no || w.len() != ni * no {
        return;
    }
    // Each input column with its weight row, paired once for every column tile.
    let ks = cols.zip(w.chunks_exact(no));
    let mut c = 0;
    while c + TC <= no {
        tile::<RR, TC, _>(out, start, ks.clone(), c, no);
        c += TC;
    }
    while TC > 8 && c + 8 <= no {
        tile::<RR, 8, _>(out, start, ks.clone(), c, no);
        c += 8;
    }
    if c + 4 <= no {
        tile::<RR, 4, _>(out, start, ks.clone(), c, no);
        c += 4;
    }
    while c < no {
        tile::<RR, 1, _>(out, start, ks.clone(), c, no);
        c += 1;
    }
}

/// `out[rr][c..c + CC] += sum_k x[rr][k] * w[k][c..c + CC]`, accumulated in registers.
#[inline(always)]
fn tile<'w, const RR: usize, const CC: usize, K: Iterator<Item = ([f32; RR], &'w [f32])>>(
    out: &mut [f32],
    start: Start<'_>,
    ks: K,
    c: usize,
    no: usize,
) {
    if c + CC > no {
        return;
    }
    // `out` is `RR` rows of `no >= c + CC` floats (`tile_rows` checked its length; a
    // `Start::Rows` source was cut to the same rows), so each row's chunk exists; row `rr`
    // is read by index, with no division by `no`.
    let row = |src: &[f32], rr: usize| {
        src.get(rr * no + c..)
            .and_then(|o| o.first_chunk::<CC>())
            .copied()
    };
    let mut acc = [[0f32; CC]; RR];
    match start {
        Start::Out => {
            for (rr, a) in acc.iter_mut().enumerate() {
                if let Some(o) = row(out, rr) {
                    *a = o;
                }
            }
        }
        Start::Zero => {}
        Start::Bias(b) => {
            if let Some(bc) = b.get(c..).and_then(|v| v.first_chunk::<CC>()) {
                acc = [*bc; RR];
            }
        }
        Start::Rows(src) => {
            for (rr, a) in acc.iter_mut().enumerate() {
                if let Some(o) = row(src, rr) {
                    *a = o;
                }
            }
        }
    }
    for (xk, wrow) in ks {
        let Some(wk) = wrow.get(c..).and_then(|v| v.first_chunk::<CC>()) else {
            break;
        };
        for rr in 0..RR {
            let xv = xk[rr];
            for j in 0..CC {
                acc[rr][j] += xv * wk[j];
            }
        }
    }
    for (rr, a) in acc.iter().enumerate() {
        if let Some(o) = out
            .get_mut(rr * no + c..)
            .and_then(|o| o.first_chunk_mut::<CC>())
        {
            *o = *a;
        }
    }
}

/// Lanes of the transposed product's dot products: the same on every target (8 partial
/// sums per dot product, reduced in one fixed tree), so results are the same bits everywhere.
const LANES: usize = 8;

/// Backward of [`matmul_acc`] with respect to its input:
/// `dx(n, ni) += dy(n, no) · w(ni, no)^T`; rows of `dx` are `dxs` apart, rows of `dy` packed.
///
/// Each `dx[r][k]` adds the dot product of `dy[r]` and `w[k]`, computed as 8 partial
/// sums over `j = l, l + LANES, ...` (in order), reduced pairwise, then the tail `j` in order.
/// Chosen at run time like [`matmul_acc`], with the same bits.
#[multiversion(targets("x86_64+avx512f+avx2+fma", "x86_64+avx2+fma"))]
pub fn matmul_t_acc(
    dx: &mut [f32],
    dxs: usize,
    dy: &[f32],
    w: &[f32],
    n: usize,
    ni: usize,
    no: usize,
) {
    debug_assert!(dy.len() >= n * no && w.len() >= ni * no);
    debug_assert!(n == 0 || dx.len() >= (n - 1) * dxs + ni);
    if no == 0 || dy.len() < n * no || w.len() < ni * no {
        return;
    }
    let rows = |r: usize| dy.part(r * no..(r + 1) * no);
    let mut r = 0;
    // x86: 4 rows share each weight row's loads (4 x 8 accumulators: 4 AVX or 8 SSE
    // registers); Arm: 2 rows (16 of the 32 FPU registers; 4 rows would spill).
    #[cfg(not(target_arch = "arm"))]
    while r + TR <= n {
        let dyr: [&[f32]; TR] = core::array::from_fn(|rr| rows(r + rr));
        let [d0, d1, d2, d3] = dyr;
        // Chunk c of the 4 rows: one zipped iterator, so the loop has no bounds check.
        let chunks = || {
            lanes(d0)
                .zip(lanes(d1))
                .zip(lanes(d2))
                .zip(lanes(d3))
                .map(|(((a, b), c), d)| [a, b, c, d])
        };
        t_rows(dx, dxs, dyr, chunks, w, r, (ni, no));
        r += TR;
    }
    #[cfg(target_arch = "arm")]
    while r + 2 <= n {
        let dyr = [rows(r), rows(r + 1)];
        let [d0, d1] = dyr;
        let chunks = || lanes(d0).zip(lanes(d1)).map(|(a, b)| [a, b]);
        t_rows(dx, dxs, dyr, chunks, w, r, (ni, no));
        r += 2;
    }
    while r < n {
        let d = rows(r);
        t_rows(dx, dxs, [d], || lanes(d).map(|a| [a]), w, r, (ni, no));
        r += 1;
    }
}

/// The chunks of [`LANES`] of a row.
#[inline(always)]
fn lanes(d: &[f32]) -> core::slice::ChunksExact<'_, f32> {
    d.chunks_exact(LANES)
}

/// Rows `r0..r0 + RR` of [`matmul_t_acc`] (`dyr`, and `chunks()` yielding their chunks of
/// [`LANES`] in order): each weight row is loaded once for `RR` rows.
#[inline(always)]
fn t_rows<'a, const RR: usize, J: Iterator<Item = [&'a [f32]; RR]>>(
    dx: &mut [f32],
    dxs: usize,
    dyr: [&'a [f32]; RR],
    chunks: impl Fn() -> J,
    w: &[f32],
    r0: usize,
    (ni, no): (usize, usize),
) {
    if dyr.iter().any(|g| g.len() != no) {
        return;
    }
    let full = no - no % LANES;
    for (k, wk) in w.chunks_exact(no).take(ni).enumerate() {
        let mut acc = [[0f32; LANES]; RR];
        for (wc, g) in wk.chunks_exact(LANES).zip(chunks()) {
            for rr in 0..RR {
                for l in 0..LANES {
                    acc[rr][l] += g[rr][l] * wc[l];
                }
            }
        }
        // On x86-64 the partial sums pass through `black_box` (no effect on any value): seeing
        // the lane reduction below, the vectoriser would otherwise keep the accumulators as
        // vectors across rows, with a shuffle per product, at 2.5x the time.
        #[cfg(target_arch = "x86_64")]
        let acc = core::hint::black_box(acc);
        for rr in 0..RR {
            let a = &acc[rr];
            let mut sum = ((a[0] + a[1]) + (a[2] + a[3])) + ((a[4] + a[5]) + (a[6] + a[7]));
            for (g, wj) in dyr[rr].part(full..).iter().zip(wk.part(full..)) {
                sum += g * wj;
            }
            if let Some(d) = dx.get_mut((r0 + rr) * dxs + k) {
                *d += sum;
            }
        }
    }
}

/// Backward of [`relu_inplace`]: zeroes `dy` where the forward output `y` is not positive.
#[inline]
pub fn relu_backward(dy: &mut [f32], y: &[f32]) {
    for (g, v) in dy.iter_mut().zip(y) {
        zero_if(g, *v <= 0.0);
    }
}

/// `*v = 0.0` if `zero`. On x86-64 every element is stored, chosen by a select, which
/// vectorises; a conditional store is a branch that mispredicts on half of the signs (so
/// rollouts of the published rope PropNet run 1.4× faster). Elsewhere (the Cortex-M4, no
/// vector unit) the conditional store, the code whose cycles the firmware figures count.
/// The same bits.
#[inline(always)]
fn zero_if(v: &mut f32, zero: bool) {
    if cfg!(target_arch = "x86_64") {
        *v = if zero { 0.0 } else { *v };
    } else if zero {
        *v = 0.0;
    }
}

/// Backward of [`linear_forward`] with respect to its input `x` (the control inputs and
/// attributes are inputs; weights are constant in control): given the forward output `y`
/// `(n, n_out)` and `dy` `(n, n_out)`, masks `dy` through the ReLU (in place) and adds
/// `dy · W^T` into `dx` `(n, n_in)`, rows `dxs` apart.
pub fn linear_backward(
    dx: &mut [f32],
    dxs: usize,
    dy: &mut [f32],
    y: &[f32],
    l: &Linear<'_>,
    n: usize,
) {
    let o = l.n_out;
    if l.relu {
        relu_backward(dy.part_mut(..n * o), y.part(..n * o));
    }
    matmul_t_acc(dx, dxs, dy, l.w, n, l.n_in, o);
}

/// `x = max(x, 0)` elementwise; NaN propagates (it is never produced from finite inputs).
#[inline]
pub fn relu_inplace(x: &mut [f32]) {
    for v in x {
        let neg = *v < 0.0;
        zero_if(v, neg);
    }
}

/// `h = act(h + y)` elementwise, `act` the ReLU if `relu`: a residual update and its
/// activation in one pass, the bits of `h += y` then [`relu_inplace`].
pub fn residual_act(h: &mut [f32], y: &[f32], relu: bool) {
    if relu {
        for (hv, &yv) in h.iter_mut().zip(y) {
            let v = *hv + yv;
            *hv = if v < 0.0 { 0.0 } else { v };
        }
    } else {
        for (hv, &yv) in h.iter_mut().zip(y) {
            *hv += yv;
        }
    }
}

/// `out(n, o) = act(x(n, i) · W + b)` for one layer; rows of `x` are `xs` apart.
pub fn linear_forward(out: &mut [f32], x: &[f32], xs: usize, l: &Linear<'_>, n: usize) {
    let o = l.n_out;
    let out = out.part_mut(..n * o);
    matmul_from(out, Start::Bias(l.b), x, xs, l.w, n, l.n_in, o);
    if l.relu {
        relu_inplace(out);
    }
}

/// `out(n, no) = x(n, ni) · w(ni, no)`, no bias: a per-object projection of one input segment.
pub fn project(out: &mut [f32], x: &[f32], xs: usize, w: &[f32], n: usize, ni: usize, no: usize) {
    matmul_from(out, Start::Zero, x, xs, w, n, ni, no);
}

/// Fills `n` rows of width `b.len()` with `b`.
pub fn fill_rows(out: &mut [f32], b: &[f32], n: usize) {
    if b.is_empty() {
        return;
    }
    for row in out.part_mut(..n * b.len()).chunks_exact_mut(b.len()) {
        copy(row, b);
    }
}

/// `out(r, o) += src(idx[k], o)` for every row `k`: gathers per-object rows to relations.
#[inline]
pub fn gather_add(out: &mut [f32], src: &[f32], idx: &[u16], o: usize) {
    if o == 0 {
        return;
    }
    for (row, &i) in out.chunks_exact_mut(o).zip(idx) {
        let s = src.part(i as usize * o..i as usize * o + o);
        for (a, b) in row.iter_mut().zip(s) {
            *a += *b;
        }
    }
}

/// `agg(recv[k], o) += act(base(k, o) + p1(recv[k], o) + p2(send[k], o))` for every
/// relation `k` in order (without `p`: `act(base(k, o))`), `act` the ReLU if `relu`: a
/// one-layer relation MLP whose pre-activations are the step-invariant `base` plus two
/// per-object projections, in one pass. The same sums, in the same order, as copying
/// `base`, [`gather_add`] of `p1` then `p2`, [`relu_inplace`] and [`scatter_add`].
pub fn relation_pass(
    agg: &mut [f32],
    base: &[f32],
    p: Option<(&[f32], &[f32])>,
    recv: &[u16],
    send: &[u16],
    o: usize,
    relu: bool,
) {
    match (p, relu) {
        (Some(p), true) => relation_pass_with::<true, true>(agg, base, p, recv, send, o),
        (Some(p), false) => relation_pass_with::<true, false>(agg, base, p, recv, send, o),
        (None, true) => relation_pass_with::<false, true>(agg, base, (&[], &[]), recv, send, o),
        (None, false) => relation_pass_with::<false, false>(agg, base, (&[], &[]), recv, send, o),
    }
}

/// [`relation_pass`] with the projections (`P`) and the ReLU (`RELU`) fixed at compile time.
#[inline(always)]
fn relation_pass_with<const P: bool, const RELU: bool>(
    agg: &mut [f32],
    base: &[f32],
    (p1, p2): (&[f32], &[f32]),
    recv: &[u16],
    send: &[u16],
    o: usize,
) {
    if o == 0 {
        return;
    }
    for ((b, &r), &s) in base.chunks_exact(o).zip(recv).zip(send) {
        let (r, s) = (r as usize * o, s as usize * o);
        let dst = agg.part_mut(r..r + o);
        if P {
            let (a, c) = (p1.part(r..r + o), p2.part(s..s + o));
            for (((d, &b), &a), &c) in dst.iter_mut().zip(b).zip(a).zip(c) {
                let mut v = b + a;
                v += c;
                if RELU && v < 0.0 {
                    v = 0.0;
                }
                *d += v;
            }
        } else {
            for (d, &b) in dst.iter_mut().zip(b) {
                let mut v = b;
                if RELU && v < 0.0 {
                    v = 0.0;
                }
                *d += v;
            }
        }
    }
}

/// `out(idx[k], o) += src(k, o)` in relation order: sums effects into their receivers.
#[inline]
pub fn scatter_add(out: &mut [f32], src: &[f32], idx: &[u16], o: usize) {
    if o == 0 {
        return;
    }
    for (row, &i) in src.chunks_exact(o).zip(idx) {
        let d = out.part_mut(i as usize * o..i as usize * o + o);
        for (a, b) in d.iter_mut().zip(row) {
            *a += *b;
        }
    }
}

/// Runs the layers `mlp` on `x(n, mlp[0].n_in)` (row stride `xs`) into `out(n, last.n_out)`,
/// ping-ponging between `a` and `b` (each at least `n * max hidden width`).
pub fn mlp_forward(
    out: &mut [f32],
    a: &mut [f32],
    b: &mut [f32],
    x: &[f32],
    xs: usize,
    mlp: &[Linear<'_>],
    n: usize,
) {
    let Some((first, rest)) = mlp.split_first() else {
        return;
    };
    let Some((last, mid)) = rest.split_last() else {
        linear_forward(out, x, xs, first, n);
        return;
    };
    linear_forward(a, x, xs, first, n);
    // After layer i the result is in `a` when i is even, in `b` when odd.
    for (i, l) in mid.iter().enumerate() {
        if i % 2 == 0 {
            linear_forward(b, a, l.n_in, l, n);
        } else {
            linear_forward(a, b, l.n_in, l, n);
        }
    }
    if mid.len() % 2 == 0 {
        linear_forward(out, a, last.n_in, last, n);
    } else {
        linear_forward(out, b, last.n_in, last, n);
    }
}

/// Whether layer `i` of a `k`-layer MLP applies its ReLU (`defer_last` drops the last one,
/// for a residual added before the activation).
#[inline]
fn applies_relu(l: &Linear<'_>, i: usize, k: usize, defer_last: bool) -> bool {
    l.relu && !(defer_last && i + 1 == k)
}

/// Floats [`mlp_finish_save`] keeps for `n` rows: `n` times the sum of the output widths.
pub fn mlp_act_floats(mlp: &[Linear<'_>], n: usize) -> usize {
    n * mlp.iter().map(|l| l.n_out).sum::<usize>()
}

/// Completes an MLP whose first layer's pre-activation `(n, mlp[0].n_out)` the caller has
/// written to `acts[..n * mlp[0].n_out]` (a factored or concatenated first layer): applies
/// its activation and the remaining layers, keeping every layer's output one after the
/// other in `acts` `(n, sum of widths)`. The last `n * last.n_out` floats are the output.
pub fn mlp_finish_save(acts: &mut [f32], mlp: &[Linear<'_>], n: usize, defer_last: bool) {
    let k = mlp.len();
    let mut off = 0;
    for (i, l) in mlp.iter().enumerate() {
        let o = l.n_out;
        if i > 0 {
            let (done, rest) = acts.split_at_mut(off.min(acts.len()));
            let x = done.part(off.wrapping_sub(n * l.n_in)..);
            let mut l = *l;
            l.relu = false;
            linear_forward(rest, x, l.n_in, &l, n);
        }
        if applies_relu(l, i, k, defer_last) {
            relu_inplace(acts.part_mut(off..off + n * o));
        }
        off += n * o;
    }
}

/// Backward of [`mlp_finish_save`]: from the gradient `dy` `(n, last.n_out)` of the output and
/// the kept `acts`, writes the gradient of the first layer's pre-activation to `dpre`
/// `(n, mlp[0].n_out)`. `ga`, `gb` are scratch of `n` times the largest width each.
#[allow(clippy::too_many_arguments)]
pub fn mlp_finish_backward(
    dpre: &mut [f32],
    dy: &[f32],
    acts: &[f32],
    mlp: &[Linear<'_>],
    n: usize,
    defer_last: bool,
    ga: &mut [f32],
    gb: &mut [f32],
) {
    let k = mlp.len();
    let Some(last) = mlp.last() else {
        return;
    };
    let mut off = mlp_act_floats(mlp, n);
    let last = last.n_out;
    copy(ga.part_mut(..n * last), dy.part(..n * last));
    let (mut g, mut h) = (ga, gb);
    for (i, l) in mlp.iter().enumerate().rev() {
        let o = l.n_out;
        off = off.wrapping_sub(n * o);
        if applies_relu(l, i, k, defer_last) {
            relu_backward(g.part_mut(..n * o), acts.part(off..off + n * o));
        }
        if i == 0 {
            copy(dpre.part_mut(..n * o), g.part(..n * o));
            return;
        }
        // d input of layer i = g · W_i^T                          (n, n_in)
        h.part_mut(..n * l.n_in).fill(0.0);
        matmul_t_acc(h, l.n_in, g, l.w, n, l.n_in, o);
        core::mem::swap(&mut g, &mut h);
    }
}

/// An MLP on `x(n, mlp[0].n_in)` (rows `xs` apart), keeping every layer's output in `acts`
/// (see [`mlp_finish_save`]).
pub fn mlp_forward_save(acts: &mut [f32], x: &[f32], xs: usize, mlp: &[Linear<'_>], n: usize) {
    let Some(l0) = mlp.first() else {
        return;
    };
    let mut l = *l0;
    l.relu = false;
    linear_forward(acts, x, xs, &l, n);
    mlp_finish_save(acts, mlp, n, false);
}

/// Backward of [`mlp_forward_save`] with respect to its input: adds `dy · J` into
/// `dx(n, n_in)` (rows `dxs` apart). `dpre` holds `n * mlp[0].n_out`; `ga`, `gb` as in
/// [`mlp_finish_backward`].
#[allow(clippy::too_many_arguments)]
pub fn mlp_backward(
    dx: &mut [f32],
    dxs: usize,
    dy: &[f32],
    acts: &[f32],
    mlp: &[Linear<'_>],
    n: usize,
    dpre: &mut [f32],
    ga: &mut [f32],
    gb: &mut [f32],
) {
    let Some(l0) = mlp.first() else {
        return;
    };
    mlp_finish_backward(dpre, dy, acts, mlp, n, false, ga, gb);
    matmul_t_acc(dx, dxs, dpre, l0.w, n, l0.n_in, l0.n_out);
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Values in [-0.5, 0.5) from a linear congruential sequence started at `seed`.
    fn uniform(seed: u32) -> impl FnMut() -> f32 {
        let mut s = seed;
        move || {
            s = s.wrapping_mul(1_103_515_245).wrapping_add(12345);
            (s >> 8) as f32 / (1u32 << 24) as f32 - 0.5
        }
    }

    /// The fused relation pass gives the bits of copy, two gathers, ReLU and scatter, with
    /// and without the projections and the ReLU, on relations that share receivers.
    #[test]
    fn relation_pass_matches_its_composite() {
        let (n, o) = (5usize, 6usize);
        let mut rnd = uniform(7);
        let mut base = [0f32; 13 * 6];
        let mut p1 = [0f32; 5 * 6];
        let mut p2 = [0f32; 5 * 6];
        let mut agg0 = [0f32; 5 * 6];
        base.iter_mut()
            .chain(p1.iter_mut())
            .chain(p2.iter_mut())
            .chain(agg0.iter_mut())
            .for_each(|v| *v = 100.0 * rnd());
        let recv: [u16; 13] = core::array::from_fn(|k| ((k * 3) % n) as u16);
        let send: [u16; 13] = core::array::from_fn(|k| ((k * 7 + 1) % n) as u16);
        for with_p in [false, true] {
            for relu in [false, true] {
                let mut want = agg0;
                let mut ra = base;
                if with_p {
                    gather_add(&mut ra, &p1, &recv, o);
                    gather_add(&mut ra, &p2, &send, o);
                }
                if relu {
                    relu_inplace(&mut ra);
                }
                scatter_add(&mut want, &ra, &recv, o);
                let mut got = agg0;
                let p = with_p.then_some((&p1[..], &p2[..]));
                relation_pass(&mut got, &base, p, &recv, &send, o, relu);
                assert_eq!(
                    got.map(f32::to_bits),
                    want.map(f32::to_bits),
                    "{with_p} {relu}"
                );
                assert_ne!(got, agg0);
            }
        }
    }

    /// The fused residual update gives the bits of `h += y` then the ReLU.
    #[test]
    fn residual_act_matches_its_composite() {
        let mut rnd = uniform(11);
        let mut h0 = [0f32; 40];
        let mut y = [0f32; 40];
        h0.iter_mut().chain(y.iter_mut()).for_each(|v| *v = rnd());
        h0[3] = -0.0;
        y[3] = -0.0;
        for relu in [false, true] {
            let mut want = h0;
            for (a, b) in want.iter_mut().zip(&y) {
                *a += *b;
            }
            if relu {
                relu_inplace(&mut want);
            }
            let mut got = h0;
            residual_act(&mut got, &y, relu);
            assert_eq!(got.map(f32::to_bits), want.map(f32::to_bits), "{relu}");
        }
    }

    /// `linear_backward` against central finite differences of `sum(c * linear(x))`.
    #[test]
    fn linear_backward_matches_finite_differences() {
        let (n, ni, no) = (3usize, 5usize, 7usize);
        let mut rnd = uniform(99);
        let mut w = [0f32; 35];
        let mut b = [0f32; 7];
        let mut x = [0f32; 15];
        let mut c = [0f32; 21];
        w.iter_mut()
            .chain(b.iter_mut())
            .chain(x.iter_mut())
            .chain(c.iter_mut())
            .for_each(|v| *v = rnd());
        for relu in [false, true] {
            let l = Linear {
                w: &w,
                b: &b,
                n_in: ni,
                n_out: no,
                relu,
            };
            let f = |x: &[f32]| -> f64 {
                let mut y = [0f32; 21];
                linear_forward(&mut y, x, ni, &l, n);
                y.iter()
                    .zip(&c)
                    .map(|(a, b)| (*a as f64) * (*b as f64))
                    .sum()
            };
            let mut y = [0f32; 21];
            linear_forward(&mut y, &x, ni, &l, n);
            let mut dy = c;
            let mut dx = [0f32; 15];
            linear_backward(&mut dx, ni, &mut dy, &y, &l, n);
            for k in 0..n * ni {
                let h = 1e-3f32;
                let (mut xp, mut xm) = (x, x);
                xp[k] += h;
                xm[k] -= h;
                let fd = (f(&xp) - f(&xm)) / (2.0 * h as f64);
                let err = (dx[k] as f64 - fd).abs() / fd.abs().max(1e-2);
                assert!(
                    err < 1e-3,
                    "relu {relu} input {k}: analytic {} fd {fd}",
                    dx[k]
                );
            }
        }
    }

    fn naive(x: &[f32], w: &[f32], b: &[f32], n: usize, ni: usize, no: usize) -> [f32; 1024] {
        let mut out = [0f32; 1024];
        for r in 0..n {
            for j in 0..no {
                let mut s = b[j];
                for k in 0..ni {
                    s += x[r * ni + k] * w[k * no + j];
                }
                out[r * no + j] = s;
            }
        }
        out
    }

    /// `linear_forward` (the kernel this CPU dispatches to) and the product at every tile
    /// width some target uses, all compiled here, against the naive order.
    #[test]
    fn tiled_matmul_is_bitwise_the_naive_order() {
        // Shapes exercising full tiles of every width, column tails and row tails.
        for &(n, ni, no) in &[
            (5usize, 7usize, 19usize),
            (4, 3, 16),
            (1, 9, 2),
            (6, 5, 33),
            (3, 1, 1),
            (2, 4, 8),
            (7, 6, 12),
            (10, 4, 16),
            (9, 8, 70),
            (5, 6, 100),
            (4, 9, 100),
            (8, 5, 20),
            (14, 3, 17),
            (3, 0, 5),
        ] {
            let mut x = [0f32; 128];
            let mut w = [0f32; 1024];
            let mut b = [0f32; 128];
            let mut rnd = uniform(12345);
            x.iter_mut().for_each(|v| *v = rnd());
            w.iter_mut().for_each(|v| *v = rnd());
            b.iter_mut().for_each(|v| *v = rnd());
            let l = Linear {
                w: &w[..ni * no],
                b: &b[..no],
                n_in: ni,
                n_out: no,
                relu: false,
            };
            let want = naive(&x, &w, &b, n, ni, no);
            let mut out = [0f32; 1024];
            linear_forward(&mut out, &x, ni, &l, n);
            let mut tiled = [[0f32; 1024]; 4];
            for o in &mut tiled {
                fill_rows(o, l.b, n);
            }
            let [t4, t8, t16, t48] = &mut tiled;
            matmul_acc_tiled::<4>(t4, Start::Out, &x, ni, l.w, n, ni, no);
            matmul_acc_tiled::<8>(t8, Start::Out, &x, ni, l.w, n, ni, no);
            matmul_acc_tiled::<16>(t16, Start::Out, &x, ni, l.w, n, ni, no);
            matmul_acc_tiled::<48>(t48, Start::Out, &x, ni, l.w, n, ni, no);
            // Accumulators started at the bias, or at zero, over an output of other values.
            let mut biased = [[7f32; 1024]; 4];
            let mut zeroed = [[7f32; 1024]; 4];
            let [b4, b8, b16, b48] = &mut biased;
            let [z4, z8, z16, z48] = &mut zeroed;
            let bias = Start::Bias(l.b);
            matmul_acc_tiled::<4>(b4, bias, &x, ni, l.w, n, ni, no);
            matmul_acc_tiled::<8>(b8, bias, &x, ni, l.w, n, ni, no);
            matmul_acc_tiled::<16>(b16, bias, &x, ni, l.w, n, ni, no);
            matmul_acc_tiled::<48>(b48, bias, &x, ni, l.w, n, ni, no);
            matmul_acc_tiled::<4>(z4, Start::Zero, &x, ni, l.w, n, ni, no);
            matmul_acc_tiled::<8>(z8, Start::Zero, &x, ni, l.w, n, ni, no);
            matmul_acc_tiled::<16>(z16, Start::Zero, &x, ni, l.w, n, ni, no);
            matmul_acc_tiled::<48>(z48, Start::Zero, &x, ni, l.w, n, ni, no);
            let mut rowed = [[7f32; 1024]; 4];
            let src: [f32; 1024] = core::array::from_fn(|i| b[i % no]);
            let [r4, r8, r16, r48] = &mut rowed;
            let rows = Start::Rows(&src[..n * no]);
            matmul_acc_tiled::<4>(r4, rows, &x, ni, l.w, n, ni, no);
            matmul_acc_tiled::<8>(r8, rows, &x, ni, l.w, n, ni, no);
            matmul_acc_tiled::<16>(r16, rows, &x, ni, l.w, n, ni, no);
            matmul_acc_tiled::<48>(r48, rows, &x, ni, l.w, n, ni, no);
            let want_zero = naive(&x, &w, &[0f32; 128], n, ni, no);
            let got = [("dispatched", &out, &want), ("4 columns", &tiled[0], &want)];
            let got = got.into_iter().chain([
                ("8 columns", &tiled[1], &want),
                ("16 columns", &tiled[2], &want),
                ("48 columns", &tiled[3], &want),
            ]);
            let started = biased.iter().map(|o| ("bias start", o, &want));
            let started = started.chain(zeroed.iter().map(|o| ("zero start", o, &want_zero)));
            let started = started.chain(rowed.iter().map(|o| ("rows start", o, &want)));
            for (name, o, want) in got.chain(started) {
                for i in 0..n * no {
                    assert_eq!(
                        o[i].to_bits(),
                        want[i].to_bits(),
                        "{name}, shape {n}x{ni}x{no} at {i}"
                    );
                }
            }
            // Nothing past the `n` rows is written.
            for o in biased.iter().chain(&zeroed).chain(&rowed) {
                assert!(o[n * no..].iter().all(|&v| v == 7.0), "shape {n}x{ni}x{no}");
            }
        }
    }

    /// The transposed product in its defined order: 8 partial sums per dot product over
    /// `j = l, l + 8, ...`, reduced in the fixed tree, then the tail in order.
    fn naive_t(dy: &[f32], w: &[f32], n: usize, ni: usize, no: usize) -> [f32; 256] {
        let mut dx = [0f32; 256];
        let full = no - no % LANES;
        for r in 0..n {
            for k in 0..ni {
                let mut a = [0f32; LANES];
                for j in 0..full {
                    a[j % LANES] += dy[r * no + j] * w[k * no + j];
                }
                let mut s = ((a[0] + a[1]) + (a[2] + a[3])) + ((a[4] + a[5]) + (a[6] + a[7]));
                for j in full..no {
                    s += dy[r * no + j] * w[k * no + j];
                }
                dx[r * ni + k] = s;
            }
        }
        dx
    }

    #[test]
    fn tiled_transposed_matmul_is_bitwise_its_defined_order() {
        // Every row count up to 9 (4-, 2- and 1-row tiles and their tails), lane tails.
        for n in 1..=9usize {
            for &(ni, no) in &[(7usize, 19usize), (3, 16), (5, 8), (2, 3)] {
                let mut dy = [0f32; 256];
                let mut w = [0f32; 256];
                let mut rnd = uniform(777 + n as u32);
                dy.iter_mut().for_each(|v| *v = rnd());
                w.iter_mut().for_each(|v| *v = rnd());
                let mut dx = [0f32; 256];
                matmul_t_acc(&mut dx, ni, &dy, &w, n, ni, no);
                let want = naive_t(&dy, &w, n, ni, no);
                for i in 0..n * ni {
                    assert_eq!(dx[i].to_bits(), want[i].to_bits(), "{n}x{ni}x{no} at {i}");
                }
            }
        }
    }
}

//! The core's matmul kernels and the layers' backward passes against nalgebra as an
//! independent oracle: the blob's row-major `(n_in, n_out)` weights viewed as a matrix, the
//! product computed in f64 by nalgebra, the core's f32 result within a few ulps of the sum's
//! magnitude. Sizes cover the register tiles' remainders (rows not a multiple of 4, columns
//! not a multiple of the tile or of the 8 lanes) and strided inputs.

use nalgebra::DMatrix;
use propnet_core::nn::{linear_backward, linear_forward, matmul_acc, matmul_t_acc, Linear};
use propnet_tasks::Rng;

fn random(rng: &mut Rng, len: usize) -> Vec<f32> {
    (0..len).map(|_| rng.uniform_f32(-1.0, 1.0)).collect()
}

/// `rows x cols` from a row-major slice with rows `stride` apart, as f64.
fn mat(v: &[f32], rows: usize, cols: usize, stride: usize) -> DMatrix<f64> {
    DMatrix::from_fn(rows, cols, |r, c| v[r * stride + c] as f64)
}

/// `got` (row-major, rows `stride` apart) matches `want` within `tol` times the magnitude
/// bound `bound` of each entry.
fn close(got: &[f32], stride: usize, want: &DMatrix<f64>, bound: &DMatrix<f64>, what: &str) {
    for r in 0..want.nrows() {
        for c in 0..want.ncols() {
            let g = got[r * stride + c] as f64;
            let tol = 1e-6 * (1.0 + bound[(r, c)]);
            assert!(
                (g - want[(r, c)]).abs() <= tol,
                "{what}: [{r}][{c}] core {g} nalgebra {} (bound {})",
                want[(r, c)],
                bound[(r, c)]
            );
        }
    }
}

const SIZES: [(usize, usize, usize); 7] = [
    (1, 1, 1),
    (3, 5, 7),
    (4, 16, 16),
    (5, 17, 9),
    (9, 33, 150),
    (13, 150, 2),
    (22, 8, 250),
];

#[test]
fn matmul_acc_is_x_times_w_plus_out() {
    let mut rng = Rng::new(11);
    for (n, ni, no) in SIZES {
        let xs = ni + 3;
        let x = random(&mut rng, n * xs);
        let w = random(&mut rng, ni * no);
        let out0 = random(&mut rng, n * no);
        let mut out = out0.clone();
        matmul_acc(&mut out, &x, xs, &w, n, ni, no);
        let (xm, wm) = (mat(&x, n, ni, xs), mat(&w, ni, no, no));
        let want = &xm * &wm + mat(&out0, n, no, no);
        let bound = xm.abs() * wm.abs() + mat(&out0, n, no, no).abs();
        close(
            &out,
            no,
            &want,
            &bound,
            &format!("matmul_acc {n}x{ni}x{no}"),
        );
    }
}

#[test]
fn matmul_t_acc_is_dy_times_w_transposed_plus_dx() {
    let mut rng = Rng::new(12);
    for (n, ni, no) in SIZES {
        let dxs = ni + 2;
        let dy = random(&mut rng, n * no);
        let w = random(&mut rng, ni * no);
        let dx0 = random(&mut rng, n * dxs);
        let mut dx = dx0.clone();
        matmul_t_acc(&mut dx, dxs, &dy, &w, n, ni, no);
        let (dym, wm) = (mat(&dy, n, no, no), mat(&w, ni, no, no));
        let want = &dym * wm.transpose() + mat(&dx0, n, ni, dxs);
        let bound = dym.abs() * wm.abs().transpose() + mat(&dx0, n, ni, dxs).abs();
        close(
            &dx,
            dxs,
            &want,
            &bound,
            &format!("matmul_t_acc {n}x{ni}x{no}"),
        );
    }
}

/// A layer's forward is `relu(x W + b)`, and its backward is the Jacobian-transpose product
/// of that function: `dx += (dy ⊙ [y > 0]) Wᵀ`.
#[test]
fn a_layer_and_its_backward_are_the_matrix_function_and_its_jacobian() {
    let mut rng = Rng::new(13);
    for (n, ni, no) in SIZES {
        for relu in [false, true] {
            let x = random(&mut rng, n * ni);
            let w = random(&mut rng, ni * no);
            let b = random(&mut rng, no);
            let l = Linear {
                w: &w,
                b: &b,
                n_in: ni,
                n_out: no,
                relu,
            };
            let mut y = vec![0f32; n * no];
            linear_forward(&mut y, &x, ni, &l, n);
            let (xm, wm) = (mat(&x, n, ni, ni), mat(&w, ni, no, no));
            let bm = DMatrix::from_fn(n, no, |_, c| b[c] as f64);
            let pre = &xm * &wm + &bm;
            let want = if relu { pre.map(|v| v.max(0.0)) } else { pre };
            let bound = xm.abs() * wm.abs() + bm.abs();
            close(
                &y,
                no,
                &want,
                &bound,
                &format!("linear {n}x{ni}x{no} relu {relu}"),
            );

            let dy0 = random(&mut rng, n * no);
            let mut dy = dy0.clone();
            let mut dx = vec![0f32; n * ni];
            linear_backward(&mut dx, ni, &mut dy, &y, &l, n);
            let mask = DMatrix::from_fn(n, no, |r, c| {
                if relu && y[r * no + c] <= 0.0 {
                    0.0
                } else {
                    1.0
                }
            });
            let g = mat(&dy0, n, no, no).component_mul(&mask);
            let want = &g * wm.transpose();
            let bound = g.abs() * wm.abs().transpose();
            close(
                &dx,
                ni,
                &want,
                &bound,
                &format!("backward {n}x{ni}x{no} relu {relu}"),
            );
        }
    }
}

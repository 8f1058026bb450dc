//! Dense-layer kernels over row-major buffers: the only arithmetic of the crate.
//!
//! Every output element is accumulated in one fixed order — bias first, then inputs
//! `k = 0..n_in` in order — whatever the tiling, so results are bit-identical on every
//! target and for every tile shape. Nothing here allocates or branches on data.
//! Backward kernels give gradients with respect to inputs only (weights are constants for
//! control and adaptation); they add into gradient buffers, zeroing is the caller's.

pub mod linear;

pub use linear::{
    fill_rows, gather_add, linear_backward, linear_forward, matmul_acc, matmul_from, matmul_t_acc,
    mlp_act_floats, mlp_backward, mlp_finish_backward, mlp_finish_save, mlp_forward,
    mlp_forward_save, project, relation_pass, relu_backward, relu_inplace, residual_act,
    scatter_add, Layers, Linear, Start,
};

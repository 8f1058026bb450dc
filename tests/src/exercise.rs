//! The blob exercise the fuzz targets (`fuzz/`, which include this file and depend on
//! propnet-core only) and the regression test share.

/// Loads `bytes` as a blob (after recomputing the header CRC if `reseal`), binds it to a
/// small workspace and runs every call on a small graph; returns what happened at each
/// stage. Must never panic, whatever the bytes: the fuzz targets and the regression test
/// run the same sequence.
pub fn exercise_blob(bytes: &[u8], reseal: bool) -> String {
    use propnet_core::blob::{CRC, PREFIX_LEN};
    use propnet_core::{Engine, Graph, Model, Workspace};
    let mut bytes = bytes.to_vec();
    if reseal && bytes.len() >= PREFIX_LEN {
        let hl = u32::from_le_bytes([bytes[12], bytes[13], bytes[14], bytes[15]]) as usize;
        if hl >= 4 && PREFIX_LEN + hl <= bytes.len() {
            let crc = CRC.checksum(&bytes[PREFIX_LEN..PREFIX_LEN + hl - 4]);
            bytes[PREFIX_LEN + hl - 4..PREFIX_LEN + hl].copy_from_slice(&crc.to_le_bytes());
        }
    }
    // The weights are read in place as f32: a 4-byte aligned copy, as flash would hold it.
    let mut words = vec![0u32; bytes.len().div_ceil(4)];
    bytemuck::cast_slice_mut::<u32, u8>(&mut words)[..bytes.len()].copy_from_slice(&bytes);
    let aligned = &bytemuck::cast_slice::<u32, u8>(&words)[..bytes.len()];
    let model = match Model::from_blob(aligned) {
        Ok(m) => m,
        Err(e) => return format!("refused: {e}"),
    };
    let mut ws = Box::new(Workspace::<4, 8, 8192>::new());
    let mut engine = match Engine::new(model.clone(), &mut ws) {
        Ok(e) => e,
        Err(e) => return format!("bind refused: {e}"),
    };
    let dims = model.spec().graph_dims();
    let Ok(mut g) = Graph::<4, 8>::new(dims) else {
        return "graph dims refused".into();
    };
    let z = [0.5f32; 8];
    for _ in 0..3 {
        let _ = g.add_object(&z[..dims.state], &z[..dims.attr], &z[..dims.action]);
    }
    let _ = g.add_relation(0, 1, &z[..dims.rel_attr]);
    let _ = g.add_relation(2, 2, &z[..dims.rel_attr]);
    let mut out = String::new();
    out += &format!("predict: {:?}\n", engine.predict(&g).map(|o| o.len()));
    out += &format!("step: {:?}\n", engine.step(&mut g));
    out += &format!("decode: {:?}\n", engine.decode(&g).map(|d| d.decoded.len()));
    let h = model.spec().history as usize;
    let zl = model.spec().latent_width();
    let a = model.spec().dims.action as usize;
    out += &format!(
        "roll: {:?}\n",
        engine
            .roll(&vec![0.1; h * zl], &vec![0.2; h * a])
            .map(|o| o.len())
    );
    out
}

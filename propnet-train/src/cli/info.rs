//! `propnet info`.

use super::prelude::*;

/// Print what a blob holds and the workspace it needs.
#[derive(clap::Args)]
pub struct Args {
    /// The blob.
    #[arg(long)]
    pub model: PathBuf,
    /// Object capacity to size the workspace for.
    #[arg(long, default_value_t = 10)]
    pub objects: usize,
    /// Relation capacity to size the workspace for.
    #[arg(long, default_value_t = 18)]
    pub relations: usize,
    /// End with one JSON line.
    #[arg(long)]
    pub json: bool,
}

/// Runs `propnet info`.
pub fn run(args: Args) -> Result<(), HostError> {
    let Args {
        model,
        objects,
        relations,
        json,
    } = args;
    let blob = AlignedBlob::read(&model)?;
    let m = blob.model()?;
    let s = m.spec();
    let b = blob.bytes();
    outln!(
        "format version {}, relation layout of the training graphs: {}",
        u32::from_le_bytes([b[8], b[9], b[10], b[11]]),
        s.relations
    );
    outln!(
        "kind {:?}, L = {}, decoder L = {}, history {}",
        s.kind,
        s.steps,
        s.decoder_steps,
        s.history
    );
    outln!("dims {:?}, dt {}", s.dims, s.dt);
    outln!("layers:");
    for (i, l) in s.layers.iter().enumerate() {
        outln!(
            "  {i:2}: {:4} -> {:4}{}",
            l.n_in,
            l.n_out,
            if l.relu { " relu" } else { "" }
        );
    }
    outln!(
        "arena at {objects} objects / {relations} relations: {} floats ({} bytes); {} multiply-adds per step",
        m.arena_floats(objects, relations),
        m.arena_bytes(objects, relations),
        m.multiply_adds(objects, relations)
    );
    outln!(
        "gradient calls (backward, MPC) at {objects} objects / {relations} relations: {} floats ({} bytes)",
        m.grad_arena_floats(objects, relations),
        4 * m.grad_arena_floats(objects, relations)
    );
    if json {
        outln!(
            "{}",
            serde_json::json!({
                "objects": objects,
                "relations": relations,
                "blob_bytes": b.len(),
                "relation_layout": s.relations.to_string(),
                "arena_bytes": m.arena_bytes(objects, relations),
                "grad_arena_bytes": 4 * m.grad_arena_floats(objects, relations),
                "multiply_adds_per_step": m.multiply_adds(objects, relations),
            })
        );
    }
    Ok(())
}

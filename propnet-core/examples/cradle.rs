//! The README's example: the shipped cradle PropNet, embedded in the binary, rolled out for
//! one second (1000 steps of 1 ms) from the left ball raised to 45°.
use propnet_core::{include_blob, Engine, Error, Graph, GraphDims, Model, Workspace};

// 64-byte aligned, read in place (from flash on a microcontroller).
static BLOB: &[u8] = include_blob!("../../models/cradle-propnet.pnb");

fn main() -> Result<(), Error> {
    let model = Model::from_blob(BLOB)?; // every check of the blob happens here, once
    let mut ws = Workspace::<10, 18, 16_384>::new(); // 65,536 bytes; a `static` on an MCU
    let mut engine = Engine::new(model, &mut ws)?; // refused, with both sizes, if too small

    // 5 balls (attr [1, 0]) on pins of length 250 from 5 anchors (attr [0, 1]) at y = 125.
    let dims = GraphDims {
        attr: 2,
        state: 4,
        action: 0,
        rel_attr: 1,
    };
    let mut g: Graph<10, 18> = Graph::new(dims)?;
    let (a, s) = (45f32.to_radians(), 250.0);
    for k in 0..5 {
        let x = -100.0 + 50.0 * k as f32;
        let (x, y) = if k == 0 {
            (x - s * a.sin(), 125.0 - s * a.cos())
        } else {
            (x, 125.0 - s)
        };
        g.add_object(&[x, y, 0.0, 0.0], &[1.0, 0.0], &[])?;
    }
    for k in 0..5 {
        g.add_object(
            &[-100.0 + 50.0 * k as f32, 125.0, 0.0, 0.0],
            &[0.0, 1.0],
            &[],
        )?;
    }
    // The authors' 18 relations: ball-anchor both ways, then neighbouring balls both ways.
    for k in 0..5 {
        g.add_relation(k, k + 5, &[0.0])?;
        g.add_relation(k + 5, k, &[0.0])?;
    }
    for k in 0..4 {
        g.add_relation(k, k + 1, &[0.0])?;
        g.add_relation(k + 1, k, &[0.0])?;
    }

    let mut peak = f32::MIN;
    for _ in 0..1000 {
        engine.step(&mut g)?; // raw states in, raw next states out
        peak = peak.max(g.state(4).map_or(f32::MIN, |s| s[1]));
    }
    println!("right ball's highest y over 1 s: {peak:.1} (at rest: -125.0)");
    Ok(())
}

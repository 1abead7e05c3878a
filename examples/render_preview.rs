//! Load a rigged asset and render its rig preview: front and side views side by side, faces coloured by
//! skin weight, the skeleton and joint names on top.
//!
//! ```sh
//! cargo run --release --example render_preview -- ASSET OUT.png
//! cargo run --release --example render_preview     # a procedural quadruped, into a temporary folder
//! ```

use rigel::asset;
use rigel::render::preview::preview_png;
use rigel::synth::{generate, Family, SynthOptions};
use std::path::PathBuf;

/// Side of each view, pixels.
const SIZE: u32 = 512;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<PathBuf> = std::env::args_os().skip(1).map(PathBuf::from).collect();
    let (rig, out) = match args.as_slice() {
        [input, out] => (asset::load(input).map_err(|e| format!("{}: {e}", input.display()))?, out.clone()),
        [] => (
            generate(Family::Quadruped, 1, &SynthOptions { resolution: 32 })?.asset,
            std::env::temp_dir().join(format!("rigel-preview-{}.png", std::process::id())),
        ),
        _ => return Err("usage: render_preview [ASSET OUT.png]".into()),
    };
    asset::write_atomic(&out, &preview_png(&rig, SIZE, true)?)?;
    println!("wrote {}", out.display());
    Ok(())
}

//! Import options shared by the asset subcommands (`inspect`, `convert`), and the output checks of the
//! subcommands that write assets (`convert`, `pose`, `skin`), made before any work.

use rigel::asset::{self, Content, Format, ImportOptions, Limits};
use std::path::Path;

#[derive(clap::Args, Debug)]
pub struct ImportArgs {
    /// Refuse meshes with more vertices than this.
    #[arg(long, default_value_t = Limits::default().max_vertices)]
    max_vertices: usize,
    /// Refuse meshes with more triangles than this.
    #[arg(long, default_value_t = Limits::default().max_triangles)]
    max_triangles: usize,
}

impl ImportArgs {
    pub fn options(&self, deform_only: bool) -> ImportOptions {
        ImportOptions {
            limits: Limits { max_vertices: self.max_vertices, max_triangles: self.max_triangles },
            deform_only,
        }
    }
}

/// Prints the importer's warnings to stderr.
pub fn print_warnings(warnings: &[String]) {
    for warning in warnings {
        errln!("warning: {warning}");
    }
}

/// Refuses `output` unless its format can hold `content`, and refuses an `output` that is one of `inputs`
/// (the same file by any path) unless `force`.
pub fn check_output(
    output: &Path,
    content: Content,
    inputs: &[&Path],
    force: bool,
) -> Result<Format, Box<dyn std::error::Error>> {
    let format = asset::output_format(output, content)?;
    let same = |input: &Path| match (output.canonicalize(), input.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => false,
    };
    if let Some(input) = inputs.iter().find(|input| !force && same(input)) {
        return Err(format!(
            "output {} is the input {}; pass --force to overwrite it",
            output.display(),
            input.display()
        )
        .into());
    }
    Ok(format)
}

/// Warns when the output format leaves out the asset's rig (an `.obj` of a rigged asset).
pub fn warn_if_rig_dropped(output: &Path, format: Format, asset: &asset::RiggedAsset) {
    if asset.skeleton.is_some() && !format.holds(Content::Rig) {
        errln!("warning: {} holds no skeleton or skin weights; they are left out", output.display());
    }
}

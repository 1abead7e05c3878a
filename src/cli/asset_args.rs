//! Import options shared by the asset subcommands (`inspect`, `convert`).

use rigel::asset::{ImportOptions, Limits};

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

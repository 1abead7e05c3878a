//! `rigel info`: what this build and machine will run with.

use super::CliResult;
use rigel_kernels::isa;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Print as JSON.
    #[arg(long)]
    json: bool,
}

pub fn run(args: Args) -> CliResult {
    let supported: Vec<&str> = isa::supported().into_iter().map(|i| i.name()).collect();
    let active = isa::active().name();
    let threads = rayon::current_num_threads();
    if args.json {
        let report = serde_json::json!({
            "version": env!("CARGO_PKG_VERSION"),
            "isa": active,
            "supported_isas": supported,
            "threads": threads,
        });
        outln!("{report}")?;
    } else {
        outln!("rigel {}", env!("CARGO_PKG_VERSION"))?;
        outln!("isa: {active} (supported: {})", supported.join(", "))?;
        outln!("threads: {threads}")?;
    }
    Ok(())
}

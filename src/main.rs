//! The `trigrasp` command line: predict grasps on an image, serve them over HTTP, inspect
//! devices, benchmark kernels and the whole model (the subcommands in `cli/`).

use std::process::ExitCode;

use clap::Parser;

mod cli;
mod line_alloc;

#[global_allocator]
static ALLOCATOR: line_alloc::LineAligned = line_alloc::LineAligned;

fn main() -> ExitCode {
    line_alloc::keep_large_blocks_in_the_heap();
    match cli::run(cli::Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

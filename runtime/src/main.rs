//! The `pipebot` executable: see the crate `pipebot` (runtime/src/lib.rs).

fn main() -> std::process::ExitCode {
    pipebot::cli::main()
}

//! The `anticipate` binary: everything lives in `anticipate-cli`.
fn main() -> std::process::ExitCode {
    match anticipate_cli::main() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            // One readable line with the whole cause chain, whatever RUST_BACKTRACE says.
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

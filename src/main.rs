//! The `anticipate` binary: everything lives in `anticipate-cli`.
fn main() -> anyhow::Result<()> {
    anticipate_cli::main()
}

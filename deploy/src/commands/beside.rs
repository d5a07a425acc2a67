//! Commands served by another program installed beside this one (`train`, `experiment`, `viz`).


use anyhow::Context;


/// Runs `program` from `package`, installed beside this command. The trainer and the
/// experiments link libtorch, so that this command does not have to.
pub(crate) fn run_beside(program: &str, package: &str, args: &[std::ffi::OsString]) -> anyhow::Result<()> {
    let exe = std::env::current_exe().context("cannot find this program's path")?;
    let path = exe.with_file_name(program);
    anyhow::ensure!(
        path.exists(),
        "{} not found: build it with `source scripts/env.sh && cargo build --release -p {package} --bin {program}`",
        path.display()
    );
    let status = std::process::Command::new(&path).args(args).status().with_context(|| format!("cannot run {}", path.display()))?;
    anyhow::ensure!(status.success(), "{program} failed ({status})");
    Ok(())
}

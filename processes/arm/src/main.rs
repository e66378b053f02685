//! `deftgrip-arm`: the arm ([`arm::process::Arm`]) on the realtime executor.

fn main() -> std::process::ExitCode {
    runtime::exec::main::<arm::process::Arm>()
}

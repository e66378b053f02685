//! `deftgrip-slip`: the slip regulator ([`slip::process::Slip`]) on the realtime executor.

fn main() -> std::process::ExitCode {
    runtime::exec::main::<slip::process::Slip>()
}

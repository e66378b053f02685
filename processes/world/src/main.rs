//! `deftgrip-world`: the simulated cell ([`world::process::WorldProcess`]) on the realtime
//! executor.

fn main() -> std::process::ExitCode {
    runtime::exec::main::<world::process::WorldProcess>()
}

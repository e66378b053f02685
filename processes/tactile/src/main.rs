//! `deftgrip-tactile`: the periodic sampler ([`tactile::process::Tactile`]) on the realtime
//! executor.

fn main() -> std::process::ExitCode {
    runtime::exec::main::<tactile::process::Tactile>()
}

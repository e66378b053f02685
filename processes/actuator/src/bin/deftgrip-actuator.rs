//! `deftgrip-actuator`: the actuator ([`actuator::process::Actuator`]) on the realtime
//! executor.

fn main() -> std::process::ExitCode {
    runtime::exec::main::<actuator::process::Actuator>()
}

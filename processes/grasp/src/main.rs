//! `deftgrip-grasp`: the grasp phase machine ([`grasp::process::Grasp`]) on the realtime
//! executor.

fn main() -> std::process::ExitCode {
    runtime::exec::main::<grasp::process::Grasp>()
}

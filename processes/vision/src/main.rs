//! `deftgrip-vision`: paper 000's indexes ([`vision::process::VisionProcess`]) on the realtime
//! executor.

fn main() -> std::process::ExitCode {
    runtime::exec::main::<vision::process::VisionProcess>()
}

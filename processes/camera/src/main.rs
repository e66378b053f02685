//! `deftgrip-camera`: the camera ([`camera::process::Camera`]) on the realtime executor.

fn main() -> std::process::ExitCode {
    runtime::exec::main::<camera::process::Camera>()
}

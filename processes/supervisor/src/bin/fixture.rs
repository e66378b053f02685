//! `deftgrip-fixture`: the fault fixtures of the supervisor's tests, one binary. It publishes
//! good samples with heartbeats, then after `after` of them plays its `fault` param: `crash`,
//! `hang`, `nan`, `range`, `stale`, `repeat`, `future` or `jump` (see [`fixture::Fault`]).

#[path = "../fixture.rs"]
mod fixture;

use fixture::{Fault, Send};
use shm_types::Sealed;

fn main() -> std::process::ExitCode {
    fixture::main(|p, n, tick, out, _| {
        let Some(fault) = p.fault else {
            eprintln!(
                "deftgrip-fixture: no `fault` in [process.params] (accepted: crash, hang, nan, range, stale, repeat, future, jump)"
            );
            std::process::exit(2);
        };
        let mut s = fixture::sample(tick.now_ns, p.token);
        match fault {
            Fault::Crash => std::process::abort(),
            Fault::Hang => loop {
                std::thread::sleep(std::time::Duration::from_secs(1));
            },
            Fault::Nan if n % 2 == 0 => s.force_n[1] = f32::NAN,
            Fault::Range if n % 2 == 0 => s.force_n[0] = 5_000.0,
            Fault::Stale if n % 2 == 0 => {
                s = fixture::sample(tick.now_ns.saturating_sub(1_000_000_000), p.token);
            }
            Fault::Future if n % 2 == 0 => {
                s = fixture::sample(tick.now_ns + 3_600_000_000_000, p.token);
            }
            Fault::Repeat | Fault::Jump => {
                return match out.send(s) {
                    Ok(stamp) => {
                        let mut again = fixture::sample(tick.now_ns, p.token);
                        again.stamp = stamp;
                        if fault == Fault::Jump {
                            again.stamp.seq += 1 << 40;
                        }
                        again.seal();
                        Send::Raw(again)
                    }
                    Err(_) => Send::Nothing,
                };
            }
            Fault::Nan | Fault::Range | Fault::Stale | Fault::Future => {}
        }
        Send::Normal(s)
    })
}

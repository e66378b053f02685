//! A fake Dynamixel X-series servo bus on a pseudo-terminal, the test double of a T42 hand.
//!
//! Prints `PTY /dev/pts/N` as its first line: open that path as the servo port. Afterwards it
//! prints one `EVENT …` line per torque change, Bus Watchdog trip, overload and corrupted
//! packet. It exits when its standard input closes (so a test that dies takes it along).
//!
//! ```text
//! deftgrip-fake-dynamixel --ids 1,2 --object-pulse 2600 --overload-after-ms 500
//! ```
//!
//! Faults are injected by lines on its standard input:
//!
//! - `mute MS`: for MS milliseconds the servos hear the host and obey, but no answer reaches
//!   it (a broken return line);
//! - `cut MS`: for MS milliseconds nothing gets through either way (a cut bus; the servos'
//!   Bus Watchdog trips if it is on);
//! - `error BITS`: the servos raise these Hardware Error Status bits (decimal or `0x…`), with
//!   their Shutdown rule.
//!
//! Each accepted line is answered by `EVENT fault …` once it is in force.

use std::io::{self, BufRead, Read, Write};
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use actuator::fake::{FakeBus, FakeServoConfig};
use clap::Parser;
use serialport::{SerialPort, TTYPort};

/// Serves simulated X-series servos on a pseudo-terminal.
#[derive(Debug, Parser)]
struct Args {
    /// Servo IDs, comma separated.
    #[arg(long, value_delimiter = ',', default_value = "1,2")]
    ids: Vec<u8>,
    /// Present Position of every servo at power-up, pulses.
    #[arg(long, default_value_t = 2048)]
    start_pulse: i32,
    /// An object stops every finger at this position when it closes (toward larger pulses).
    #[arg(long)]
    object_pulse: Option<i32>,
    /// Raise the Overload error once the current has been at its goal limit this long.
    #[arg(long)]
    overload_after_ms: Option<u64>,
}

fn main() -> ExitCode {
    let args = Args::parse();
    match run(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("deftgrip-fake-dynamixel: {e}");
            ExitCode::FAILURE
        }
    }
}

fn run(args: &Args) -> Result<(), String> {
    if args.ids.is_empty()
        || args
            .ids
            .iter()
            .any(|&id| id > actuator::dynamixel::protocol::MAX_ID)
    {
        return Err(format!(
            "--ids {:?}: give one or more IDs from 0 to 252",
            args.ids
        ));
    }
    let (mut master, slave) =
        TTYPort::pair().map_err(|e| format!("cannot open a pseudo-terminal: {e}"))?;
    let name = slave.name().ok_or("the pseudo-terminal has no name")?;
    // The host opens the slave by name; closing ours lets each host's close reset the tty.
    drop(slave);
    let stdout = io::stdout();
    let mut out = stdout.lock();
    writeln!(out, "PTY {name}")
        .and_then(|()| out.flush())
        .map_err(|e| e.to_string())?;

    let stop = Arc::new(AtomicBool::new(false));
    let stop_on_eof = Arc::clone(&stop);
    let (faults_tx, faults) = mpsc::channel();
    std::thread::spawn(move || {
        let mut line = String::new();
        let stdin = io::stdin();
        while stdin.lock().read_line(&mut line).is_ok_and(|n| n > 0) {
            match Fault::parse(line.trim()) {
                Ok(Some(f)) => {
                    if faults_tx.send(f).is_err() {
                        break;
                    }
                }
                Ok(None) => {}
                Err(e) => eprintln!("deftgrip-fake-dynamixel: {e}"),
            }
            line.clear();
        }
        stop_on_eof.store(true, Ordering::Relaxed);
    });

    let configs: Vec<FakeServoConfig> = args
        .ids
        .iter()
        .map(|&id| FakeServoConfig {
            id,
            start_pulse: args.start_pulse,
            object_pulse: args.object_pulse,
            overload_after_ms: args.overload_after_ms,
        })
        .collect();
    let start = Instant::now();
    let now_ns = || start.elapsed().as_nanos() as u64;
    let mut bus = FakeBus::new(&configs, now_ns());
    master
        .set_timeout(Duration::from_millis(1))
        .map_err(|e| e.to_string())?;
    let mut buf = [0u8; 512];
    let mut rx = Vec::with_capacity(1024);
    let mut tx = Vec::with_capacity(1024);
    let mut events = Vec::new();
    // Until when answers are lost (mute) and instructions too (cut).
    let mut mute_until = start;
    let mut cut_until = start;
    while !stop.load(Ordering::Relaxed) {
        for f in faults.try_iter() {
            let until = Instant::now() + Duration::from_millis(f.ms());
            match f {
                Fault::Mute(_) => mute_until = until,
                Fault::Cut(_) => cut_until = until,
                Fault::Error(bits) => bus.raise_error(bits, &mut events),
            }
            writeln!(out, "EVENT fault {f}")
                .and_then(|()| out.flush())
                .map_err(|e| e.to_string())?;
        }
        match master.read(&mut buf) {
            Ok(n) => rx.extend_from_slice(&buf[..n]),
            Err(e) if e.kind() == io::ErrorKind::TimedOut => {}
            // No host has the port open (EIO on the master side): wait for one.
            Err(_) => std::thread::sleep(Duration::from_millis(1)),
        }
        let now = now_ns();
        let instant = Instant::now();
        if instant < cut_until {
            // Nothing reaches the servos.
            rx.clear();
        }
        bus.advance(now, &mut events);
        bus.receive(&mut rx, now, &mut tx, &mut events);
        if !tx.is_empty() {
            if instant >= mute_until && instant >= cut_until {
                // A host that went away takes its answer with it.
                let _ = master.write_all(&tx).and_then(|()| master.flush());
            }
            tx.clear();
        }
        for e in events.drain(..) {
            writeln!(out, "{e}")
                .and_then(|()| out.flush())
                .map_err(|e| e.to_string())?;
        }
    }
    Ok(())
}

/// A fault injected from the standard input.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Fault {
    /// No answers for this many milliseconds.
    Mute(u64),
    /// Nothing through for this many milliseconds.
    Cut(u64),
    /// Raise these Hardware Error Status bits.
    Error(u8),
}

impl Fault {
    /// Parses one line; `None` for an empty one.
    fn parse(line: &str) -> Result<Option<Fault>, String> {
        let mut words = line.split_whitespace();
        let (Some(verb), arg, None) = (words.next(), words.next(), words.next()) else {
            return if line.is_empty() {
                Ok(None)
            } else {
                Err(format!(
                    "{line:?}: expected `mute MS`, `cut MS` or `error BITS`"
                ))
            };
        };
        let ms = || {
            arg.and_then(|a| a.parse::<u64>().ok())
                .ok_or_else(|| format!("{line:?}: `{verb}` takes a duration in milliseconds"))
        };
        match verb {
            "mute" => Ok(Some(Fault::Mute(ms()?))),
            "cut" => Ok(Some(Fault::Cut(ms()?))),
            "error" => {
                let bits = arg.and_then(|a| match a.strip_prefix("0x") {
                    Some(hex) => u8::from_str_radix(hex, 16).ok(),
                    None => a.parse::<u8>().ok(),
                });
                bits.map(|b| Some(Fault::Error(b))).ok_or_else(|| {
                    format!("{line:?}: `error` takes Hardware Error Status bits, 0 to 255")
                })
            }
            _ => Err(format!(
                "{line:?}: expected `mute MS`, `cut MS` or `error BITS`"
            )),
        }
    }

    fn ms(self) -> u64 {
        match self {
            Fault::Mute(ms) | Fault::Cut(ms) => ms,
            Fault::Error(_) => 0,
        }
    }
}

impl std::fmt::Display for Fault {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Fault::Mute(ms) => write!(f, "mute {ms}"),
            Fault::Cut(ms) => write!(f, "cut {ms}"),
            Fault::Error(bits) => write!(f, "error {bits:#04x}"),
        }
    }
}

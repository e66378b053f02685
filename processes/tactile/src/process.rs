//! The tactile sampler as a graph process ([`runtime::contract::Process`]): periodic
//! (50–1000 Hz), each release takes the newest reading of its backend, never blocking, and
//! sends it on `tactile/sample`.
//!
//! Backends: `sim` (the newest `world/tactile` of the simulated cell), `serial` (a reader
//! thread parses the board's lines; the step takes its newest reading), `replay` (a CSV or
//! MCAP recording, paced from the first release).

use std::path::Path;

use runtime::contract::{InPort, Inbox, Outbox, Ports, Process, StepError, Wake};
use runtime::{Flow, Invalid, ProcessSpec, Release};
use shm_types::{ProcessState, TactileSample, service};

use crate::replay::{Player, Recording};
use crate::serial::SerialReader;
use crate::{Reading, TactileParams, check_period, check_silent, from_world};

/// Where readings come from.
enum Backend {
    /// The world's `world/tactile`.
    Sim,
    /// The board on a serial port.
    Serial(SerialReader),
    /// A recording, its player made at the first release.
    Replay {
        recording: Option<Recording>,
        player: Option<Player>,
    },
}

/// The `tactile` process.
pub struct Tactile {
    name: String,
    n_tactels: usize,
    period_ns: u64,
    repeat: bool,
    backend: Backend,
    state: ProcessState,
    published: u64,
    wrong_size: u64,
}

impl std::fmt::Debug for Tactile {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Tactile")
            .field("name", &self.name)
            .field("published", &self.published)
            .field("wrong_size", &self.wrong_size)
            .finish_non_exhaustive()
    }
}

impl Tactile {
    /// Samples sent so far.
    pub fn published(&self) -> u64 {
        self.published
    }
}

impl Process for Tactile {
    const KIND: &'static str = "tactile";
    type Params = TactileParams;
    const PORTS: Ports = Ports {
        // The sampler takes the newest reading at its own rate; the world's 1 kHz
        // publications need not wake it.
        inputs: &[InPort::optional(service::WORLD_TACTILE).quiet()],
        outputs: &[service::TACTILE_SAMPLE],
    };

    fn new(params: &TactileParams, entry: &ProcessSpec) -> Result<Self, Invalid> {
        let Release::Periodic(period) = entry.release else {
            return Err(Invalid::new("", crate::NOT_PERIODIC));
        };
        let period = check_period(period).map_err(|e| Invalid::new("", e.to_string()))?;
        if entry.backend == "serial" {
            check_silent(params.silent_ms, period)
                .map_err(|e| Invalid::new(e.key, format!("{} given; {}", e.value, e.accepted)))?;
        }
        let backend = match entry.backend.as_str() {
            "sim" => {
                runtime::contract::require_input(entry, service::WORLD_TACTILE, "the sim backend")?;
                Backend::Sim
            }
            "serial" => Backend::Serial(SerialReader::spawn(params.serial()).map_err(|e| {
                Invalid::new("device", format!("cannot start the serial reader: {e}"))
            })?),
            _ => {
                let recording = Recording::load(Path::new(&params.file))
                    .map_err(|e| Invalid::new("file", e.to_string()))?;
                if recording.n_tactels != params.n_tactels {
                    return Err(Invalid::new(
                        "n_tactels",
                        format!(
                            "{} has {} force columns but `n_tactels` = {}",
                            params.file, recording.n_tactels, params.n_tactels
                        ),
                    ));
                }
                Backend::Replay {
                    recording: Some(recording),
                    player: None,
                }
            }
        };
        tracing::info!(process = %entry.name, backend = %entry.backend, "sampling {} tactels every {period:?}", params.n_tactels);
        Ok(Tactile {
            name: entry.name.clone(),
            n_tactels: params.n_tactels,
            period_ns: period.as_nanos() as u64,
            repeat: params.repeat,
            backend,
            state: ProcessState::Running,
            published: 0,
            wrong_size: 0,
        })
    }

    fn step(
        &mut self,
        wake: Wake,
        now_ns: u64,
        inbox: &mut impl Inbox,
        out: &mut impl Outbox,
    ) -> Result<Flow, StepError> {
        if wake == Wake::Input {
            return Ok(Flow::Continue);
        }
        let reading: Option<Reading> = match &mut self.backend {
            Backend::Sim => {
                let mut newest: Option<TactileSample> = None;
                while let Some(s) = inbox.next::<TactileSample>(service::WORLD_TACTILE)? {
                    newest = Some(s);
                }
                self.state = ProcessState::Running;
                newest.map(|s| from_world(&s, now_ns))
            }
            Backend::Serial(reader) => {
                // A lost board is a fault the supervisor answers (HOLD at the grip held).
                self.state = reader.stats().process_state();
                reader.latest().0
            }
            Backend::Replay { recording, player } => {
                let player = match (player.as_mut(), recording.take()) {
                    (Some(p), _) => p,
                    (None, Some(r)) => {
                        player.insert(Player::new(r, now_ns + self.period_ns, self.repeat))
                    }
                    (None, None) => return Ok(Flow::Stop),
                };
                if player.finished() {
                    return Ok(Flow::Stop);
                }
                player.poll(now_ns)
            }
        };
        if let Some(r) = reading {
            if r.n_tactels as usize == self.n_tactels {
                out.send(service::TACTILE_SAMPLE, r.to_sample())?;
                self.published += 1;
            } else {
                self.wrong_size += 1;
            }
        }
        Ok(Flow::Continue)
    }

    fn state(&self) -> ProcessState {
        self.state
    }

    fn stop(&mut self) {
        let serial = match &self.backend {
            Backend::Serial(r) => format!(", serial {:?}", r.stats()),
            _ => String::new(),
        };
        tracing::info!(
            process = %self.name,
            "stopped: {} samples published, {} readings of the wrong size{serial}",
            self.published, self.wrong_size
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use runtime::contract::{Mailbox, Sent};
    use serialport::SerialPort;
    use shm_types::AnyMessage;
    use std::io::Write;
    use std::time::{Duration, Instant};

    /// A serial tactile process on the slave end of a pseudo-terminal.
    fn serial_process(device: &str) -> Tactile {
        let text = format!(
            "[graph]\nname = \"t\"\nprefix = \"tactile_process_test\"\n\n[[process]]\nname = \"tactile\"\nkind = \"tactile\"\nbackend = \"serial\"\noutputs = [\"tactile/sample\"]\nperiod = \"10 ms\"\n[process.params]\ndevice = \"{device}\"\nsilent_ms = 100\n"
        );
        let g = runtime::Graph::parse(Path::new("t.toml"), &text, None, 2).unwrap();
        let entry = &g.processes[0];
        let params: TactileParams = g.checked_params(entry).unwrap();
        Tactile::new(&params, entry).unwrap()
    }

    /// One release: the forces it published, if any.
    fn release(t: &mut Tactile, inbox: &mut Mailbox, out: &mut Sent) -> Option<Vec<f32>> {
        let now = runtime::monotonic_ns();
        out.begin(now);
        t.step(Wake::Release, now, inbox, out).unwrap();
        out.messages.iter().find_map(|(_, m)| match m {
            AnyMessage::TactileSample(s) => Some(s.forces().to_vec()),
            _ => None,
        })
    }

    #[test]
    fn the_sampler_publishes_no_implausible_force_and_reports_a_garbage_stream_faulted() {
        let (mut master, slave) = serialport::TTYPort::pair().expect("a pseudo-terminal pair");
        let mut t = serial_process(&slave.name().unwrap());
        let (mut inbox, mut out) = (Mailbox::default(), Sent::default());
        let start = Instant::now();
        while t.state() != ProcessState::Running {
            assert!(
                start.elapsed() < Duration::from_secs(5),
                "the board never opened"
            );
            release(&mut t, &mut inbox, &mut out);
            std::thread::sleep(Duration::from_millis(10));
        }
        // A good line, then 1e30 N: only the good one is published.
        master.write_all(b"1,1000,1.5,2.5\n").unwrap();
        std::thread::sleep(Duration::from_millis(30));
        assert_eq!(release(&mut t, &mut inbox, &mut out), Some(vec![1.5, 2.5]));
        master.write_all(b"2,2000,1e30,2.5\n").unwrap();
        std::thread::sleep(Duration::from_millis(30));
        assert_eq!(release(&mut t, &mut inbox, &mut out), None);
        // Garbage only, every 10 ms: the heartbeat state turns Faulted, nothing is published.
        let garbage = Instant::now();
        let mut faulted = None;
        while garbage.elapsed() < Duration::from_secs(2) {
            master.write_all(b"\xff\xfe,zz\n").unwrap();
            std::thread::sleep(Duration::from_millis(10));
            assert_eq!(release(&mut t, &mut inbox, &mut out), None);
            if t.state() == ProcessState::Faulted {
                faulted = Some(garbage.elapsed());
                break;
            }
        }
        let after = faulted.expect("a garbage stream is a lost board");
        assert!(
            after < Duration::from_millis(300),
            "Faulted after {after:?}"
        );
        assert_eq!(t.published(), 1);
        // Valid lines again: Running, publishing.
        master.write_all(b"3,3000,1.0,1.0\n").unwrap();
        std::thread::sleep(Duration::from_millis(50));
        assert_eq!(release(&mut t, &mut inbox, &mut out), Some(vec![1.0, 1.0]));
        assert_eq!(t.state(), ProcessState::Running);
        drop(slave);
    }
}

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
